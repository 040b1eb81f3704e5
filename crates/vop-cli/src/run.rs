//! The sub-commands: a parsed command line → its pipeline request → the summary printed. Every
//! rule (presets, validation, resume, hand-over of features) lives in `vop-pipeline` and the
//! libraries under it.

use crate::cli::{Cli, Command};
use crate::progress::Bars;
use vop_graph::builder::BuildResult;
use vop_pipeline::graph::{Built, GraphOutcome};
use vop_pipeline::{MergeOutcome, Outcome, Result, Run};

/// Runs the parsed command line.
pub fn run(cli: &Cli) -> Result<()> {
    let g = &cli.global;
    let bars = Bars::new(g.quiet);
    let run = Run {
        seed: g.seed,
        progress: &bars,
    };
    let say = |line: String| {
        if !g.quiet {
            eprintln!("vop: {line}");
        }
    };
    let out = |o: &std::path::Path| o.display().to_string();
    match (&cli.command, cli.command.run(run)?) {
        (Command::Index(r), Outcome::Index(o)) => say(format!(
            "indexed {} images ({} new, {} skipped) with {} → {}",
            o.images,
            o.new,
            o.skipped,
            o.embedder,
            out(&r.out)
        )),
        (Command::Vocab(r), Outcome::Vocab(words)) => {
            say(format!("vocabulary of {words} words → {}", out(&r.out)));
        }
        (Command::Merge(r), Outcome::Merge(MergeOutcome::Candidates { files, pairs })) => say(
            format!("{files} candidates files, {pairs} pairs → {}", out(&r.out)),
        ),
        (Command::Merge(r), Outcome::Merge(MergeOutcome::Index { shards, images })) => {
            say(format!(
                "{shards} shards, {images} images → {}",
                out(&r.out)
            ));
        }
        (Command::Retrieve(r), Outcome::Retrieve(o)) => say(format!(
            "{} candidate pairs for {} images → {}",
            o.pairs,
            o.images,
            r.out.as_deref().map_or_else(String::new, out)
        )),
        (Command::Positions(r), Outcome::Positions(o)) => say(format!(
            "{} of {} photos have a position → {}",
            o.with_position,
            o.photos,
            out(&r.out)
        )),
        (Command::Verify(r), Outcome::Verify(o)) => say(format!(
            "verified {} pairs ({} could not be verified) → {}",
            o.verified,
            o.failed,
            out(&r.out)
        )),
        (_, Outcome::Features(o)) => {
            for f in &o.skipped {
                eprintln!("vop: skipped {f}");
            }
            say(format!(
                "features of {} images ({} from the cache before, {} skipped)",
                o.images,
                o.cached_before,
                o.skipped.len()
            ));
        }
        // `graph` and `pairs`; the request and its outcome are the same command by construction.
        (_, o) => {
            if let Some(graph) = o.graph() {
                graph_summary(graph, g.quiet);
            }
        }
    }
    Ok(())
}

/// Prints what a graph-building run did: failed verifications always, the rest unless quiet.
fn graph_summary(o: &GraphOutcome, quiet: bool) {
    match o {
        GraphOutcome::Planned { pending, plan } => {
            if !quiet {
                eprintln!(
                    "vop: {pending} pairs to verify before the graph is complete → {}",
                    plan.display()
                );
            }
        }
        GraphOutcome::Built(b) => {
            for line in &b.could_not_verify {
                eprintln!("vop: could not verify {line}");
            }
            if !quiet {
                built_summary(b);
            }
        }
    }
}

fn built_summary(built: &Built) {
    let Built {
        build: b,
        written,
        out,
        database,
        ..
    } = built;
    if let Some((db, s)) = database {
        eprintln!(
            "vop: database {}: {} images, {} two-view geometries, {} inlier matches",
            db.display(),
            s.images,
            s.geometries,
            s.matches
        );
    }
    let s = &b.stats;
    let (ps, pok, pf) = s.percentages();
    eprintln!(
        "vop: {} images, {} candidate edges; processed {} (skipped {:.0}%, successful {:.0}%, failed {:.0}%); \
         {} RANSACs ({} speculative wasted, {} densification) vs {} for verify-all",
        s.images, s.candidate_edges, s.processed, ps, pok, pf, s.ransac_runs, s.speculative_wasted, s.densify_ransacs, s.naive_ransacs
    );
    let singles = b.components.iter().filter(|c| c.len() == 1).count();
    eprintln!(
        "vop: {} components (largest {}, {} singletons); {} tree + {} extra + {} initial-pair edges; wrote {} pairs → {}",
        s.components,
        s.max_component,
        singles,
        b.tree_edges.len(),
        b.extra_edges.len(),
        b.init_edges.len(),
        written,
        out.display()
    );
    init_summary(b);
    for s in &built.mapper_starts {
        let scene = s.scene.map_or(String::new(), |k| format!(" {k}"));
        eprintln!(
            "vop: scene{scene} ({} photos) has no pair COLMAP's default initial-pair rule takes \
             (vop's best start: {} {}{}); map it alone with:",
            s.scene_size,
            s.images[0],
            s.images[1],
            s.image_ids
                .map_or(String::new(), |[x, y]| format!(" (image ids {x} {y})")),
        );
        eprintln!(
            "vop:   colmap mapper … --image_list_path <its photos, one per line> {}",
            s.colmap_flags()
        );
        eprintln!("vop:   pycolmap: {}", s.pycolmap());
    }
}

fn init_summary(b: &BuildResult) {
    let s = &b.stats;
    if b.inits.iter().any(|i| i.pair.is_some()) || s.init_missing > 0 {
        eprintln!(
            "vop: initial pairs: {} of {} scenes have one ({} added, {} RANSACs searched)",
            b.inits.iter().filter(|i| i.pair.is_some()).count(),
            b.inits.len(),
            s.init_added,
            s.init_ransacs
        );
    }
}
