//! The persistent planner against the stateless `vop graph --verified … --plan …` rounds and the
//! in-process run, on a real fixture: the same plan in every round, the same outputs at the end.

// Test helpers may unwrap, as the tests themselves do (clippy.toml): a panic fails the test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use serde_json::json;
use std::path::{Path, PathBuf};
use vop_pipeline::requests::{
    from_json, FeaturesRequest, GraphRequest, PairsRequest, VerifyRequest,
};
use vop_pipeline::{GraphOutcome, Planner, Run};

const SEED: u64 = 3;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fixtures")
        .join(name)
}

fn run() -> Run<'static> {
    static QUIET: vop_io::NoProgress = vop_io::NoProgress;
    Run {
        seed: SEED,
        progress: &QUIET,
    }
}

fn request<T: serde::de::DeserializeOwned + serde::Serialize>(v: &serde_json::Value) -> T {
    from_json("test", v).unwrap()
}

/// Verifies `plan` in two shards into `dir` (what any scheduler does with a round).
fn verify_round(cands: &Path, images: &Path, plan: &Path, cache: &Path, dir: &Path, tag: &str) {
    for s in 0..2 {
        let req: VerifyRequest = request(&json!({
            "candidates": cands, "images": images, "pairs": plan, "shard": [s, 2],
            "feature_cache": cache, "out": dir.join(format!("{tag}_{s}.jsonl")),
        }));
        vop_pipeline::verify(&req, run()).unwrap();
    }
}

/// The in-process run of `set` in `d` (pairs `direct.txt`, report `direct.json`, candidates
/// `c.txt`) and its verifier features in the cache `features/`: what every round verifies from.
fn in_process(d: &Path, set: &str) -> (PathBuf, PathBuf, PathBuf) {
    let images = fixture(set);
    let (cands, cache) = (d.join("c.txt"), d.join("features"));
    let direct: PairsRequest = request(&json!({
        "image_dir": images, "out": d.join("direct.txt"), "report": d.join("direct.json"),
        "save_candidates": cands,
    }));
    vop_pipeline::pairs(&direct, run()).unwrap();
    let features: FeaturesRequest = request(&json!({"image_dir": images, "feature_cache": cache}));
    vop_pipeline::features(&features, run()).unwrap();
    (images, cands, cache)
}

#[test]
fn the_planner_asks_the_stateless_rounds_and_writes_the_in_process_outputs() {
    let d = tempfile::tempdir().unwrap();
    let p = |n: &str| d.path().join(n);
    let (images, cands, cache) = in_process(d.path(), "sacre_coeur");

    // Stateless rounds into `stateless/`, the planner into `kept/`: each round's plans must agree.
    for dir in ["stateless", "kept"] {
        std::fs::create_dir(p(dir)).unwrap();
    }
    let graph = |dir: &str, out: &str| -> GraphRequest {
        request(&json!({
            "candidates": cands, "images": images, "out": p(out), "report": p(&format!("{out}.json")),
            "verified": [p(dir)], "plan": p(&format!("{dir}.plan")),
        }))
    };
    let mut planner = Planner::start(&graph("kept", "kept.txt"), SEED).unwrap();
    let mut rounds = 0;
    loop {
        let stateless = vop_pipeline::graph(&graph("stateless", "stateless.txt"), run()).unwrap();
        let kept = planner.step(&p("kept.plan")).unwrap();
        match (&stateless, &kept) {
            (
                GraphOutcome::Planned { pending: a, .. },
                GraphOutcome::Planned { pending: b, .. },
            ) => {
                assert_eq!(a, b, "round {rounds}");
                assert_eq!(
                    std::fs::read(p("stateless.plan")).unwrap(),
                    std::fs::read(p("kept.plan")).unwrap(),
                    "round {rounds}: the same pairs in the same order"
                );
            }
            (GraphOutcome::Built(_), GraphOutcome::Built(_)) => break,
            _ => panic!("round {rounds}: one finished, the other did not"),
        }
        assert!(
            !p("kept.txt").exists(),
            "no pairs file before the graph is complete"
        );
        let tag = format!("r{rounds}");
        verify_round(
            &cands,
            &images,
            &p("stateless.plan"),
            &cache,
            &p("stateless"),
            &tag,
        );
        verify_round(&cands, &images, &p("kept.plan"), &cache, &p("kept"), &tag);
        rounds += 1;
        assert!(rounds < 40, "rounds end");
    }
    assert!(rounds >= 2, "{rounds} rounds");
    assert!(planner.records() > 0);
    for (a, b) in [("direct.txt", "kept.txt"), ("direct.json", "kept.txt.json")] {
        assert_eq!(
            std::fs::read(p(a)).unwrap(),
            std::fs::read(p(b)).unwrap(),
            "{a} against {b}"
        );
    }
    assert!(
        planner.step(&p("kept.plan")).is_err(),
        "a finished planner says so"
    );
}

/// A driver that died and restarted: the new planner reads every record on disk before the
/// builder asks anything, so it asks only what is missing, and a planner dropped mid-build
/// writes nothing.
#[test]
fn a_restarted_planner_asks_only_what_is_missing() {
    let d = tempfile::tempdir().unwrap();
    let p = |n: &str| d.path().join(n);
    let (images, cands, cache) = in_process(d.path(), "fountain");
    std::fs::create_dir(p("v")).unwrap();
    let req: GraphRequest = request(&json!({
        "candidates": cands, "images": images, "out": p("out.txt"), "verified": [p("v")],
    }));
    let mut first = Planner::start(&req, SEED).unwrap();
    let GraphOutcome::Planned { pending, .. } = first.step(&p("plan0")).unwrap() else {
        panic!("nothing verified yet")
    };
    assert!(pending > 0);
    verify_round(&cands, &images, &p("plan0"), &cache, &p("v"), "r0");
    drop(first);
    assert!(
        !p("out.txt").exists(),
        "a planner dropped mid-build writes nothing"
    );
    let mut again = Planner::start(&req, SEED).unwrap();
    match again.step(&p("plan1")).unwrap() {
        GraphOutcome::Planned { .. } => {
            let asked = std::fs::read_to_string(p("plan1")).unwrap();
            let done = std::fs::read_to_string(p("plan0")).unwrap();
            assert!(
                asked.lines().all(|l| !done.lines().any(|d| d == l)),
                "the restarted planner asks again for a pair already verified"
            );
        }
        GraphOutcome::Built(_) => {}
    }
    // Records made with another seed are refused, naming the file.
    let mut other = Planner::start(&req, SEED + 1).unwrap();
    let err = other.step(&p("plan2")).unwrap_err().to_string();
    assert!(
        err.contains("r0_") && err.contains("another --seed"),
        "{err}"
    );
}
