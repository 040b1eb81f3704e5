//! indicatif progress bars on stderr, hidden with --quiet or when stderr is not a terminal.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::sync::Mutex;
use std::time::Instant;
use vop_io::{Progress, Skipped};

/// A bar of `len` steps titled `what`.
pub fn bar(len: usize, what: &str, quiet: bool) -> ProgressBar {
    let pb = ProgressBar::with_draw_target(
        Some(len as u64),
        if quiet {
            ProgressDrawTarget::hidden()
        } else {
            ProgressDrawTarget::stderr()
        },
    );
    pb.set_style(
        ProgressStyle::with_template("{prefix:>10} [{bar:30}] {pos}/{len} {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    pb.set_prefix(what.to_string());
    pb
}

/// A stage under way: its bar, name and start.
struct Stage {
    bar: ProgressBar,
    name: &'static str,
    start: Instant,
}

impl Stage {
    /// Clears the bar and logs how long the stage took (`-v`: each stage's time).
    fn finish(self) {
        self.bar.finish_and_clear();
        tracing::info!(
            "stage {}: {} steps in {:.2} s",
            self.name,
            self.bar.position(),
            self.start.elapsed().as_secs_f64()
        );
    }
}

/// The libraries' progress hook as one bar per stage; notes go to stderr unless quiet, skipped
/// files always (they are one-line errors about the user's files).
pub struct Bars {
    quiet: bool,
    current: Mutex<Option<Stage>>,
}

impl Bars {
    /// Bars shown unless `quiet`.
    pub fn new(quiet: bool) -> Self {
        Bars {
            quiet,
            current: Mutex::new(None),
        }
    }

    fn with(&self, f: impl FnOnce(&mut Option<Stage>)) {
        f(&mut self
            .current
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner));
    }
}

impl Progress for Bars {
    fn begin(&self, stage: &'static str, len: usize) {
        let quiet = self.quiet;
        self.with(|c| {
            if let Some(s) = c.take() {
                s.finish();
            }
            *c = Some(Stage {
                bar: bar(len, stage, quiet),
                name: stage,
                start: Instant::now(),
            });
        });
    }
    fn advance(&self, n: usize) {
        self.with(|c| {
            if let Some(s) = c {
                s.bar.inc(n as u64);
            }
        });
    }
    fn end(&self) {
        self.with(|c| {
            if let Some(s) = c.take() {
                s.finish();
            }
        });
    }
    fn note(&self, message: &str) {
        if !self.quiet {
            eprintln!("vop: {message}");
        }
    }
    fn skipped(&self, file: &Skipped) {
        eprintln!("vop: skipped {}", file.line());
    }
}
