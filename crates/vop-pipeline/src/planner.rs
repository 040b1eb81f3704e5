//! A `vop graph --verified … --plan …` that stays: the builder runs once, in a thread of its own,
//! and waits at each window of pairs that nobody has verified yet. A scheduler verifies that
//! window anywhere (`vop verify`), and the next [`Planner::step`] reads only the files it has not
//! read before and lets the builder go on. So a round costs what the builder does in it, not a
//! replay of every round before it from every record on disk (which is what a stateless
//! `vop graph --verified` does, and what grows with the collection; docs/scale.md).
//!
//! The rounds, their plans and the outputs are those of the stateless protocol: the builder asks
//! the same windows in the same order, and once nothing is missing it writes exactly what an
//! in-process run writes.

use crate::error::{PipelineError, Result};
use crate::graph::GraphOutcome;
use crate::graph::{build_and_write, read_candidates, verified_files, Earlier, External};
use crate::requests::GraphRequest;
use crate::run::Run;
use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use vop_graph::verify::{RecordedVerifier, Verification, Verifier};
use vop_graph::GraphError;
use vop_io::NoProgress;

/// Locks `m`, also after a thread that held it panicked (the records stay valid: each file is
/// added whole or not at all).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// What the builder thread tells the planner.
enum Event {
    /// These pairs (builder positions) of the current window have no record yet.
    Ask(Vec<(usize, usize)>),
    /// The build ended: written, or failed.
    Done(Result<GraphOutcome>),
}

/// The builder's verifier: answers from the shared records, and hands a window with missing
/// pairs to the planner, waiting until the planner says more records are in.
struct Asking {
    records: Arc<Mutex<RecordedVerifier>>,
    events: Sender<Event>,
    answered: Mutex<Receiver<()>>,
}

impl Verifier for Asking {
    fn verify(&self, a: usize, b: usize, seed: u64) -> vop_graph::error::Result<Verification> {
        self.verify_batch(&[(a, b, seed)])
            .pop()
            .unwrap_or(Err(GraphError::NotVerified { a, b }))
    }

    fn verify_batch(
        &self,
        pairs: &[(usize, usize, u64)],
    ) -> Vec<vop_graph::error::Result<Verification>> {
        // The builder keeps every answer (each pair is asked once), so the records hand theirs
        // over: the driver holds each verification once.
        let answer = |r: &mut RecordedVerifier| -> Vec<_> {
            pairs.iter().map(|&(a, b, s)| r.take(a, b, s)).collect()
        };
        loop {
            let missing: Vec<(usize, usize)> = {
                let r = lock(&self.records);
                pairs
                    .iter()
                    .map(|&(a, b, _)| (a.min(b), a.max(b)))
                    .filter(|&(a, b)| !r.has(a, b))
                    .collect()
            };
            // A window the records cover is answered at once; one that they do not, once the
            // planner has read more (or, when it is gone, with the missing pairs unverified,
            // which ends the build as pending).
            if missing.is_empty()
                || self.events.send(Event::Ask(missing)).is_err()
                || lock(&self.answered).recv().is_err()
            {
                return answer(&mut lock(&self.records));
            }
        }
    }
}

/// A persistent planner for verification done elsewhere (see the module documentation).
pub struct Planner {
    names: Vec<String>,
    verified: Vec<PathBuf>,
    read: HashSet<PathBuf>,
    records: Arc<Mutex<RecordedVerifier>>,
    seed: u64,
    events: Receiver<Event>,
    answer: Sender<()>,
    /// Whether the builder waits for an answer (it asked, or has not started, and the planner
    /// has not answered).
    waiting: bool,
    /// The builder; `None` once it ended (the planner has finished).
    thread: Option<JoinHandle<()>>,
}

impl Planner {
    /// Starts the builder on `req` (its `verified` files and folders are where the records
    /// will be; its `plan` is ignored: each [`Planner::step`] names its own). Nothing is read
    /// from the verified folders until the first step.
    pub fn start(req: &GraphRequest, seed: u64) -> Result<Planner> {
        if req.verified.is_empty() {
            return Err(crate::error::usage(
                "a planner needs --verified: where the verified-pairs files will be",
            ));
        }
        let cands = read_candidates(req)?;
        let names = cands.names.clone();
        let records = Arc::new(Mutex::new(RecordedVerifier::default()));
        let (events_tx, events) = channel();
        let (answer, answered) = channel();
        let verifier = Asking {
            records: Arc::clone(&records),
            events: events_tx.clone(),
            answered: Mutex::new(answered),
        };
        let (images, out, settings) = (req.images.clone(), req.out.clone(), req.graph.clone());
        let shared = Arc::clone(&records);
        let thread = std::thread::Builder::new()
            .name("vop-planner".into())
            .spawn(move || {
                static QUIET: NoProgress = NoProgress;
                // The first step reads what is already on disk before the builder asks anything.
                if lock(&verifier.answered).recv().is_err() {
                    return;
                }
                let outcome = build_and_write(
                    &cands,
                    &images,
                    &out,
                    &settings,
                    Run {
                        seed,
                        progress: &QUIET,
                    },
                    Earlier::default(),
                    Some(External::Asked {
                        verifier: Box::new(verifier),
                        records: shared,
                    }),
                );
                let _ = events_tx.send(Event::Done(outcome));
            })
            .map_err(|e| PipelineError::Threads {
                threads: 1,
                reason: e.to_string(),
            })?;
        Ok(Planner {
            names,
            verified: req.verified.clone(),
            read: HashSet::new(),
            records,
            seed,
            events,
            answer,
            waiting: true,
            thread: Some(thread),
        })
    }

    /// Reads the verified files not read before, lets the builder go on, and returns at its next
    /// window with missing pairs ([`GraphOutcome::Planned`]: they are written to `plan`, in the
    /// format of `vop graph --plan`) or at its end ([`GraphOutcome::Built`], every output
    /// written). After the end, or an error, every further step returns the same error.
    pub fn step(&mut self, plan: &Path) -> Result<GraphOutcome> {
        if self.thread.is_none() {
            return Err(crate::error::usage("the planner has finished"));
        }
        self.read_new()?;
        if self.waiting {
            self.waiting = false;
            // The builder re-checks the window against the records just read.
            let _ = self.answer.send(());
        }
        match self.events.recv() {
            Ok(Event::Ask(todo)) => {
                self.waiting = true;
                self.write_plan(plan, &todo)?;
                Ok(GraphOutcome::Planned {
                    pending: todo.len(),
                    plan: plan.to_path_buf(),
                })
            }
            Ok(Event::Done(outcome)) => {
                if let Some(t) = self.thread.take() {
                    let _ = t.join();
                }
                if outcome.is_ok() {
                    // An empty plan once complete, as `vop graph --plan` writes it.
                    self.write_plan(plan, &[])?;
                }
                outcome
            }
            Err(_) => {
                self.thread = None;
                Err(crate::error::usage(
                    "the planner's builder stopped without a result",
                ))
            }
        }
    }

    /// `pairs` (builder positions) as a `vop graph --plan` file.
    fn write_plan(&self, plan: &Path, pairs: &[(usize, usize)]) -> Result<()> {
        let format = vop_score::pairs_file::PairFormat::Colmap;
        vop_score::pairs_file::write(plan, &self.names, pairs, format)?;
        Ok(())
    }

    /// Verified pairs read so far.
    pub fn records(&self) -> usize {
        lock(&self.records).len()
    }

    /// Adds every file of the verified folders that was not read before, checking its seeds.
    fn read_new(&mut self) -> Result<()> {
        let files: Vec<PathBuf> = verified_files(&self.verified)?
            .into_iter()
            .filter(|f| !self.read.contains(f))
            .collect();
        for f in files {
            let file = vop_graph::verify::verified_file::read(&f, &self.names)?;
            lock(&self.records).add_checked(
                file,
                &f.display().to_string(),
                self.seed,
                &self.names,
            )?;
            self.read.insert(f);
        }
        Ok(())
    }
}

/// `vop graph --verified … --plan FILE --each-round CMD`: every round from one process, CMD run
/// through `sh -c` after each plan is written (VOP_PLAN, VOP_ROUND, VOP_PENDING in its
/// environment) to verify it into the verified folder.
pub(crate) fn each_round(req: &GraphRequest, command: &str, run: Run) -> Result<GraphOutcome> {
    let Some(plan) = req.plan.as_deref() else {
        return Err(crate::error::usage("--each-round needs --plan"));
    };
    let mut planner = Planner::start(req, run.seed)?;
    let mut round = 0;
    loop {
        crate::error::check_cancelled(run.progress)?;
        let pending = match planner.step(plan)? {
            GraphOutcome::Planned { pending, .. } => pending,
            built @ GraphOutcome::Built(_) => return Ok(built),
        };
        run.progress
            .note(&format!("round {round}: {pending} pairs to verify"));
        let failed = |status: String| PipelineError::RoundCommand {
            round,
            command: command.to_string(),
            status,
        };
        let status = std::process::Command::new("sh")
            .arg("-c")
            .arg(command)
            .env("VOP_PLAN", plan)
            .env("VOP_ROUND", round.to_string())
            .env("VOP_PENDING", pending.to_string())
            .status()
            .map_err(|e| failed(format!("could not start: {e}")))?;
        if !status.success() {
            return Err(failed(status.to_string()));
        }
        round += 1;
    }
}

impl Drop for Planner {
    /// Stops the builder: it is answered nothing more, so it ends as pending and writes nothing.
    fn drop(&mut self) {
        if let Some(t) = self.thread.take() {
            // Closing the answer channel ends the builder's wait (or its next one).
            self.answer = channel().0;
            let _ = t.join();
        }
    }
}
