//! Integration tests of the `vop` binary on the real fixture photos.

// Test helpers may unwrap, as the tests themselves do (clippy.toml): a panic fails the test.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::{BTreeSet, HashMap};
use std::path::Path;
use std::process::Output;

mod common;
use common::{fixture, ok, refused, root, vop};

fn images_in(dir: &str) -> BTreeSet<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| Path::new(n).extension().is_some_and(|e| e == "jpg"))
        .collect()
}

fn read_pairs(p: &Path) -> Vec<(String, String)> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(' ').collect();
            assert_eq!(f.len(), 2, "line {l:?}");
            (f[0].to_string(), f[1].to_string())
        })
        .collect()
}

fn components(names: &BTreeSet<String>, pairs: &[(String, String)]) -> usize {
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    let idx: HashMap<&String, usize> = names.iter().enumerate().map(|(i, n)| (n, i)).collect();
    let mut parent: Vec<usize> = (0..names.len()).collect();
    for (a, b) in pairs {
        let (x, y) = (find(&mut parent, idx[a]), find(&mut parent, idx[b]));
        parent[x] = y;
    }
    (0..names.len())
        .filter(|&i| find(&mut parent, i) == i)
        .count()
}

#[test]
fn pairs_on_fixture_photos_cover_every_image_and_connect_them() {
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("pairs.txt");
    let report = d.path().join("report.json");
    let set = fixture("sacre_coeur");
    ok(&[
        "pairs",
        &set,
        "--out",
        out.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "-q",
    ]);
    let names = images_in(&set);
    let pairs = read_pairs(&out);
    let mut seen = BTreeSet::new();
    for (a, b) in &pairs {
        assert_ne!(a, b, "self pair");
        assert!(
            names.contains(a) && names.contains(b),
            "unknown name in {a} {b}"
        );
        assert!(
            seen.insert((a.min(b).clone(), a.max(b).clone())),
            "repeated pair {a} {b}"
        );
    }
    let covered: BTreeSet<String> = pairs
        .iter()
        .flat_map(|(a, b)| [a.clone(), b.clone()])
        .collect();
    assert_eq!(covered, names, "every image appears");
    assert_eq!(components(&names, &pairs), 1, "selected graph is connected");
    assert!(
        pairs.len() < names.len() * (names.len() - 1) / 2,
        "fewer pairs than exhaustive"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["format"], "vop-report");
    assert_eq!(r["version"], 1);
    assert_eq!(r["stats"]["components"], 1);
    let skipped = r["stats"]["skipped"].as_u64().unwrap();
    let runs = r["stats"]["ransac_runs"].as_u64().unwrap();
    let naive = r["stats"]["naive_ransacs"].as_u64().unwrap();
    assert!(
        runs < naive,
        "builder ran {runs} RANSACs, verify-all would run {naive}"
    );
    assert!(skipped > 0);
}

/// Runs `vop pairs SET` with `--threads 1` and `--threads 2` (plus `extra`), writing the pairs,
/// the report and the file of `third` (`--save-candidates` or `--save-geometry`) into `dir`;
/// asserts the three outputs are byte-identical and returns them.
fn pairs_with_one_and_two_threads(
    dir: &Path,
    set: &str,
    third: &str,
    extra: &[&str],
) -> [Vec<u8>; 3] {
    let mut outs = Vec::new();
    for threads in ["1", "2"] {
        let p = dir.join(format!("p{threads}.txt"));
        let r = dir.join(format!("r{threads}.json"));
        let t = dir.join(format!("t{threads}.txt"));
        let mut args = vec![
            "pairs",
            set,
            "--out",
            p.to_str().unwrap(),
            "--report",
            r.to_str().unwrap(),
            third,
            t.to_str().unwrap(),
            "--threads",
            threads,
            "-q",
        ];
        args.extend_from_slice(extra);
        ok(&args);
        outs.push([
            std::fs::read(&p).unwrap(),
            std::fs::read(&r).unwrap(),
            std::fs::read(&t).unwrap(),
        ]);
    }
    assert!(
        outs[0] == outs[1],
        "outputs differ between --threads 1 and 2"
    );
    outs.swap_remove(0)
}

#[test]
fn same_seed_gives_byte_identical_outputs_for_any_thread_count() {
    let d = tempfile::tempdir().unwrap();
    let set = fixture("sacre_coeur");
    pairs_with_one_and_two_threads(d.path(), &set, "--save-candidates", &["--seed", "7"]);
}

#[test]
fn initial_pair_search_is_bounded_reported_and_thread_independent() {
    // Forward motion: no pair meets COLMAP's start criteria, so every scene's search runs to its
    // budget, and must give the same outputs whatever the thread count.
    let d = tempfile::tempdir().unwrap();
    let set = fixture("lund_forward");
    let outs = pairs_with_one_and_two_threads(
        d.path(),
        &set,
        "--save-geometry",
        &["--no-upsample", "--init-max-ransacs", "6"],
    );
    let report: serde_json::Value = serde_json::from_slice(&outs[1]).unwrap();
    let stats = &report["stats"];
    assert!(stats["init_ransacs"].as_u64().unwrap() <= 6, "{stats}");
    let scene = &report["initial_pairs"][0];
    assert_eq!(scene["size"], 12);
    // No pair meets COLMAP's default start criteria here: either one does after relaxing them
    // (a weak pair whose pose estimate wanders), or the scene has a hint for the mapper.
    if scene["pair"].is_null() {
        assert_eq!(stats["init_missing"], 1, "{stats}");
        assert_eq!(scene["mapper_hint"]["init_max_forward_motion"], 1.0);
    } else {
        assert!(scene["relaxation"].as_u64().unwrap() >= 1, "{scene}");
    }
    // Every selected edge carries its geometry; the strong ones are forward motion.
    for e in report["edges"].as_array().unwrap() {
        let fwd = e["forward_motion"]
            .as_f64()
            .expect("pose of a selected edge");
        if e["inliers"].as_u64().unwrap() >= 100 {
            assert!(fwd > 0.95, "{e}");
            assert!(e["tri_angle_deg"].as_f64().unwrap() < 16.0, "{e}");
        }
    }
    // The geometry file is read back by the replay verifier.
    let cands = d.path().join("c.txt");
    ok(&[
        "pairs",
        &set,
        "--out",
        d.path().join("p3.txt").to_str().unwrap(),
        "--save-candidates",
        cands.to_str().unwrap(),
        "--no-upsample",
        "-q",
    ]);
    let replay_report = d.path().join("rr.json");
    ok(&[
        "graph",
        cands.to_str().unwrap(),
        "--images",
        &set,
        "--out",
        d.path().join("p4.txt").to_str().unwrap(),
        "--verifier",
        "replay",
        "--replay",
        d.path().join("t1.txt").to_str().unwrap(),
        "--report",
        replay_report.to_str().unwrap(),
        "--init-max-ransacs",
        "6",
        "-q",
    ]);
    let rr: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&replay_report).unwrap()).unwrap();
    assert!(rr["edges"].as_array().unwrap()[0]["tri_angle_deg"].is_f64());
}

#[test]
fn corrupt_and_empty_files_are_named_and_skipped() {
    let d = tempfile::tempdir().unwrap();
    let src = fixture("sacre_coeur");
    let good: Vec<String> = images_in(&src).into_iter().take(4).collect();
    for n in &good {
        std::fs::copy(Path::new(&src).join(n), d.path().join(n)).unwrap();
    }
    std::fs::write(d.path().join("empty.jpg"), b"").unwrap();
    let bytes = std::fs::read(Path::new(&src).join(&good[0])).unwrap();
    std::fs::write(d.path().join("truncated.jpg"), &bytes[..bytes.len() / 3]).unwrap();
    std::fs::write(
        d.path().join("corrupt.png"),
        b"\x89PNG\r\n\x1a\nthis is not a png",
    )
    .unwrap();
    let out = d.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let pairs = out.join("pairs.txt");
    let idx = out.join("x.vopi");
    let o = ok(&[
        "index",
        d.path().to_str().unwrap(),
        "--out",
        idx.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    for bad in ["empty.jpg", "truncated.jpg", "corrupt.png"] {
        assert_eq!(
            err.lines().filter(|l| l.contains(bad)).count(),
            1,
            "{bad} named once in:\n{err}"
        );
    }
    assert!(err.contains("3 skipped"), "{err}");
    let o = ok(&[
        "pairs",
        d.path().to_str().unwrap(),
        "--out",
        pairs.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("empty.jpg") && err.contains("corrupt.png"),
        "{err}"
    );
    let listed: BTreeSet<String> = read_pairs(&pairs)
        .into_iter()
        .flat_map(|(a, b)| [a, b])
        .collect();
    assert!(
        listed.iter().all(|n| good.contains(n)),
        "only good images in {listed:?}"
    );
}

#[test]
fn usage_and_input_errors_exit_1() {
    let o = vop(["pairs", "/nonexistent/dir", "--out", "/tmp/x.txt"]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("/nonexistent/dir") && err.lines().count() == 1,
        "{err}"
    );
    assert_eq!(vop(["pairs"]).status.code(), Some(1));
    assert_eq!(vop(["--help"]).status.code(), Some(0));
}

/// One exit-code rule for every command: a failed output write is a failure (2), whichever command
/// writes; a bad argument or a missing input is the user's to fix (1).
#[test]
fn output_write_failures_exit_2_and_input_errors_exit_1_in_every_command() {
    let d = tempfile::tempdir().unwrap();
    let set = fixture("fountain");
    let p = |n: &str| d.path().join(n).display().to_string();
    let nowhere = |n: &str| format!("/nonexistent-vop-dir/{n}");
    let fast = ["--embedder", "grad"];
    let code = |args: &[&str]| {
        let o = vop(args);
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        (o.status.code(), err)
    };
    let (c, err) = code(&[&["index", &set, "--out", &nowhere("i.vopi")][..], &fast].concat());
    assert_eq!(c, Some(2), "index: {err}");
    assert!(err.contains("/nonexistent-vop-dir/i.vopi"), "{err}");
    ok(&[&["index", &set, "--out", &p("i.vopi")][..], &fast].concat());
    let (c, err) = code(&["retrieve", &p("i.vopi"), "--out", &nowhere("c.txt")]);
    assert_eq!(c, Some(2), "retrieve: {err}");
    ok(&["retrieve", &p("i.vopi"), "--out", &p("c.txt")]);
    let graph = |out: &str, extra: &[&str]| {
        code(
            &[
                &[
                    "graph",
                    &p("c.txt"),
                    "--images",
                    &set,
                    "--out",
                    out,
                    "--no-upsample",
                ][..],
                extra,
            ]
            .concat(),
        )
    };
    let (c, err) = graph(&nowhere("p.txt"), &[]);
    assert_eq!(c, Some(2), "graph: {err}");
    let (c, err) = graph(&p("p.txt"), &["--report", &nowhere("r.json")]);
    assert_eq!(c, Some(2), "graph report: {err}");
    let (c, err) = code(
        &[
            &["pairs", &set, "--out", &nowhere("p.txt"), "--no-upsample"][..],
            &fast,
        ]
        .concat(),
    );
    assert_eq!(c, Some(2), "pairs: {err}");
    // Input and usage errors: 1.
    let (c, err) = code(&["retrieve", &p("missing.vopi"), "--out", &p("c2.txt")]);
    assert_eq!(c, Some(1), "missing index: {err}");
    let (c, err) = graph(&p("p.txt"), &["--window", "0"]);
    assert_eq!(c, Some(1), "window 0: {err}");
    assert!(
        err.contains("window") && err.trim().lines().count() == 1,
        "{err}"
    );
    let (c, err) = graph(&p("p.txt"), &["--verifier", "replay"]);
    assert_eq!(c, Some(1), "replay without file: {err}");
    let (c, err) =
        code(&[&["index", &set, "--out", &p("o.vopi"), "--embedder", "onnx"][..]].concat());
    assert_eq!(c, Some(1), "onnx without model: {err}");
    assert!(err.contains("--model"), "{err}");
}

/// N machines index one collection: `vop vocab` once, `vop index --shard i/n` each, `vop merge`:
/// the merged index is the single run's, byte for byte (bag-of-words and gradient embedders).
#[test]
fn shards_merge_into_the_single_run_index_byte_for_byte() {
    let d = tempfile::tempdir().unwrap();
    let set = fixture("fountain");
    let p = |n: &str| d.path().join(n).display().to_string();
    for (tag, extra) in [("bow", vec![]), ("grad", vec!["--embedder", "grad"])] {
        let whole = p(&format!("{tag}_whole.vopi"));
        ok(&[&["index", &set, "--out", &whole][..], &extra].concat());
        let mut shard_args: Vec<String> = Vec::new();
        if tag == "bow" {
            let vocab = p("vocab.json");
            ok(&["vocab", &set, "--out", &vocab]);
            shard_args = vec!["--vocab".into(), vocab];
            // Without the shared vocabulary a bag-of-words shard is refused.
            refused(
                &["index", &set, "--out", &p("x.vopi"), "--shard", "0/3"],
                "vop vocab",
            );
        }
        let mut shards = Vec::new();
        for i in 0..3 {
            let out = p(&format!("{tag}_{i}.vopi"));
            let sh = format!("{i}/3");
            let mut args: Vec<&str> = vec!["index", &set, "--out", &out, "--shard", &sh];
            args.extend(shard_args.iter().map(String::as_str));
            args.extend(&extra);
            ok(&args);
            shards.push(out);
        }
        // Any order.
        let merged = p(&format!("{tag}_merged.vopi"));
        let mut args: Vec<&str> = vec!["merge"];
        args.extend(shards.iter().rev().map(String::as_str));
        args.extend(["--out", &merged]);
        ok(&args);
        assert_eq!(
            std::fs::read(&whole).unwrap(),
            std::fs::read(&merged).unwrap(),
            "{tag}: merged shards differ from the single run"
        );
        // The same shard twice is refused.
        let o = vop(["merge", &shards[0], &shards[0], "--out", &p("dup.vopi")]);
        assert_eq!(o.status.code(), Some(1), "{tag}");
        // Retrieval in query slices against the whole index, merged: the single run's file.
        let whole_c = p(&format!("{tag}_whole.txt"));
        ok(&["retrieve", &merged, "--out", &whole_c]);
        let mut parts = Vec::new();
        for i in 0..3 {
            let out = p(&format!("{tag}_q{i}.txt"));
            ok(&[
                "retrieve",
                &merged,
                "--out",
                &out,
                "--queries",
                &format!("{i}/3"),
            ]);
            parts.push(out);
        }
        let merged_c = p(&format!("{tag}_merged.txt"));
        let mut args: Vec<&str> = vec!["merge"];
        args.extend(parts.iter().map(String::as_str));
        args.extend(["--out", &merged_c]);
        ok(&args);
        assert_eq!(
            std::fs::read(&whole_c).unwrap(),
            std::fs::read(&merged_c).unwrap(),
            "{tag}: merged query slices differ from the single retrieval"
        );
    }
}

/// Any scheduler runs the builder's verification rounds: `vop graph --verified DIR --plan TODO`
/// lists what the next round needs, `vop verify` (in shards, anywhere) answers it, and once nothing
/// is missing the pairs and the report are exactly the in-process run's.
#[test]
fn verification_rounds_run_elsewhere_give_the_in_process_outputs() {
    let d = tempfile::tempdir().unwrap();
    let set = fixture("sacre_coeur");
    let p = |n: &str| d.path().join(n).display().to_string();
    let (cands, parts, todo, cache) = (p("c.txt"), p("parts"), p("todo.txt"), p("features"));
    std::fs::create_dir(&parts).unwrap();
    ok(&[
        "pairs",
        &set,
        "--out",
        &p("direct.txt"),
        "--report",
        &p("direct.json"),
        "--save-candidates",
        &cands,
        "--seed",
        "3",
    ]);
    ok(&[
        "features",
        &set,
        "--feature-cache",
        &cache,
        "--shard",
        "0/2",
    ]);
    ok(&[
        "features",
        &set,
        "--feature-cache",
        &cache,
        "--shard",
        "1/2",
    ]);
    let graph_args = |out: &str, verified: &str, plan: &str| -> Vec<String> {
        let report = p(&format!("{out}.json"));
        [
            "graph",
            &cands,
            "--images",
            &set,
            "--out",
            &p(out),
            "--report",
            &report,
            "--verified",
            verified,
            "--plan",
            plan,
            "--seed",
            "3",
        ]
        .map(String::from)
        .to_vec()
    };
    let graph = |out: &str| ok(&graph_args(out, &parts, &todo));
    let mut rounds = 0;
    loop {
        graph("ext.txt");
        let n = std::fs::read_to_string(&todo).unwrap().lines().count();
        if n == 0 {
            break;
        }
        assert!(
            !Path::new(&p("ext.txt")).exists(),
            "no pairs file before the graph is complete"
        );
        for s in 0..2 {
            ok(&[
                "verify",
                &cands,
                "--images",
                &set,
                "--pairs",
                &todo,
                "--seed",
                "3",
                "--feature-cache",
                &cache,
                "--shard",
                &format!("{s}/2"),
                "--out",
                &p(&format!("parts/r{rounds}_{s}.jsonl")),
            ]);
        }
        rounds += 1;
        assert!(rounds < 40, "rounds end");
    }
    assert!(rounds >= 2, "{rounds} rounds");
    assert_eq!(
        std::fs::read(p("direct.txt")).unwrap(),
        std::fs::read(p("ext.txt")).unwrap()
    );
    assert_eq!(
        std::fs::read(p("direct.json")).unwrap(),
        std::fs::read(p("ext.txt.json")).unwrap()
    );
    // The same rounds from one process (`--each-round`): the builder kept between rounds, the
    // command verifying each plan, the same outputs.
    let kept = p("kept");
    std::fs::create_dir(&kept).unwrap();
    let verify_each = format!(
        "for s in 0 1; do '{vop}' -q verify '{cands}' --images '{set}' --pairs \"$VOP_PLAN\" \
         --seed 3 --feature-cache '{cache}' --shard $s/2 --out '{kept}'/r${{VOP_ROUND}}_$s.jsonl \
         || exit 1; done; echo \"$VOP_PENDING\" >> '{kept}'/pending.log",
        vop = env!("CARGO_BIN_EXE_vop"),
    );
    let mut args = graph_args("kept.txt", &kept, &p("kept_plan.txt"));
    args.extend(["--each-round".to_string(), verify_each]);
    let o = vop(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let log = std::fs::read_to_string(format!("{kept}/pending.log")).unwrap();
    assert_eq!(log.lines().count(), rounds, "one command per round");
    assert_eq!(std::fs::read_to_string(p("kept_plan.txt")).unwrap(), "");
    for (a, b) in [("direct.txt", "kept.txt"), ("direct.json", "kept.txt.json")] {
        assert_eq!(
            std::fs::read(p(a)).unwrap(),
            std::fs::read(p(b)).unwrap(),
            "{b}"
        );
    }
    // A round whose command fails stops the run (exit 2, naming the round), writing no pairs.
    let fresh = p("fresh");
    std::fs::create_dir(&fresh).unwrap();
    let mut args = graph_args("never.txt", &fresh, &p("fresh_plan.txt"));
    args.extend(["--each-round".to_string(), "exit 7".to_string()]);
    let o = vop(&args);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("round 0: `exit 7` exit status: 7"), "{err}");
    assert!(!Path::new(&p("never.txt")).exists());
    // Results made with another seed are refused, not silently used.
    refused(
        &[
            "graph",
            &cands,
            "--images",
            &set,
            "--out",
            &p("x.txt"),
            "--verified",
            &parts,
            "--plan",
            &todo,
            "--seed",
            "4",
        ],
        "another --seed",
    );
    // A pairs list naming an image outside the candidates is a one-line usage error.
    std::fs::write(p("bad.txt"), "nothere.jpg other.jpg\n").unwrap();
    refused(
        &[
            "verify",
            &cands,
            "--images",
            &set,
            "--pairs",
            &p("bad.txt"),
            "--out",
            &p("v.jsonl"),
        ],
        "nothere.jpg",
    );
}

/// `--bow-features verifier`: the embedder reads the verifier's features, so `vop pairs` extracts
/// every photo once (the verifier takes all of them over from the index stage); a vocabulary
/// learned from one kind of features refuses to embed with the other.
#[test]
fn shared_features_are_extracted_once_and_vocabularies_keep_their_kind() {
    let d = tempfile::tempdir().unwrap();
    let set = fixture("fountain");
    let n = images_in(&set).len();
    let p = |f: &str| d.path().join(f).display().to_string();
    let handed = |o: &Output| -> usize {
        let err = String::from_utf8_lossy(&o.stderr).to_string();
        let line = err
            .lines()
            .find(|l| l.contains("handed over from the index stage"))
            .unwrap_or_else(|| panic!("no hand-over line in {err}"));
        line.split("features: ")
            .nth(1)
            .unwrap()
            .split(' ')
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let shared = ok(&[
        "-v",
        "pairs",
        &set,
        "--out",
        &p("s.txt"),
        "--bow-features",
        "verifier",
    ]);
    assert_eq!(handed(&shared), n, "every photo extracted once, for both");
    // The default: the embedder's own-resolution features and the verifier's upsampled ones
    // come from one pass per photo, and the verifier extracts nothing again.
    let own = ok(&["-v", "pairs", &set, "--out", &p("o.txt")]);
    assert_eq!(handed(&own), n, "own features: one pass for both");
    ok(&[
        "vocab",
        &set,
        "--out",
        &p("v.json"),
        "--bow-features",
        "verifier",
    ]);
    let (vocab, out) = (p("v.json"), p("x.vopi"));
    let shard = [
        "index", &set, "--vocab", &vocab, "--shard", "0/2", "--out", &out,
    ];
    refused(&shard, "--bow-features");
    ok(&[&shard[..], &["--bow-features", "verifier"]].concat());
}

#[test]
fn index_retrieve_graph_steps_and_embedder_mismatch() {
    let d = tempfile::tempdir().unwrap();
    let set = fixture("sacre_coeur");
    let p = |n: &str| d.path().join(n).display().to_string();
    ok(&["index", &set, "--out", &p("a.vopi")]);
    ok(&[
        "retrieve",
        &p("a.vopi"),
        "--out",
        &p("c.txt"),
        "--top-k",
        "5",
    ]);
    let text = std::fs::read_to_string(p("c.txt")).unwrap();
    assert!(text.starts_with("# vop-candidates 1\n"));
    let lines: Vec<&str> = text.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(lines.len(), 10 * 5);
    ok(&[
        "graph",
        &p("c.txt"),
        "--images",
        &set,
        "--out",
        &p("pairs.txt"),
        "--paper",
        "--save-geometry",
        &p("g.txt"),
    ]);
    // Re-running the builder on the recorded geometry gives the same pairs without any image work.
    ok(&[
        "graph",
        &p("c.txt"),
        "--images",
        "/nonexistent",
        "--out",
        &p("pairs2.txt"),
        "--paper",
        "--verifier",
        "replay",
        "--replay",
        &p("g.txt"),
    ]);
    assert_eq!(
        std::fs::read(p("pairs.txt")).unwrap(),
        std::fs::read(p("pairs2.txt")).unwrap()
    );
    // An index of another embedder is refused when mixed.
    ok(&[
        "index",
        &set,
        "--out",
        &p("h.vopi"),
        "--embedder",
        "histogram",
    ]);
    refused(
        &[
            "retrieve",
            &p("a.vopi"),
            "--out",
            &p("x.txt"),
            "--new-only",
            &p("h.vopi"),
        ],
        "embedder mismatch",
    );
    let o = vop(["index", &set, "--out", &p("h.vopi"), "--append"]);
    assert_eq!(
        o.status.code(),
        Some(1),
        "append with another embedder is refused"
    );
}

#[test]
fn append_then_retrieve_equals_indexing_everything() {
    let d = tempfile::tempdir().unwrap();
    let set = fixture("sacre_coeur");
    let part = d.path().join("part");
    std::fs::create_dir(&part).unwrap();
    for n in images_in(&set).into_iter().take(6) {
        std::fs::copy(Path::new(&set).join(&n), part.join(&n)).unwrap();
    }
    let p = |n: &str| d.path().join(n).display().to_string();
    // The gradient embedder has no collection-dependent state: appending equals indexing at once.
    let grad = ["--embedder", "grad"];
    ok(&[
        &["index", part.to_str().unwrap(), "--out", &p("inc.vopi")][..],
        &grad,
    ]
    .concat());
    ok(&[
        &["index", &set, "--out", &p("inc.vopi"), "--append"][..],
        &grad,
    ]
    .concat());
    ok(&[&["index", &set, "--out", &p("full.vopi")][..], &grad].concat());
    ok(&["retrieve", &p("inc.vopi"), "--out", &p("a.txt")]);
    ok(&["retrieve", &p("full.vopi"), "--out", &p("b.txt")]);
    assert!(
        std::fs::read(p("a.txt")).unwrap() == std::fs::read(p("b.txt")).unwrap(),
        "appended index retrieves differently"
    );
    // The bag-of-words vocabulary is learned at the first indexing and kept by --append, so the
    // appended images use the same words (and the same embedder identity) as the first ones.
    ok(&["index", part.to_str().unwrap(), "--out", &p("bow.vopi")]);
    let before = vop_score::index::Index::open(Path::new(&p("bow.vopi"))).unwrap();
    ok(&["index", &set, "--out", &p("bow.vopi"), "--append"]);
    let after = vop_score::index::Index::open(Path::new(&p("bow.vopi"))).unwrap();
    assert_eq!(after.len(), images_in(&set).len());
    assert_eq!(before.embedder(), after.embedder());
    assert_eq!(before.header().vocabulary, after.header().vocabulary);
    assert_eq!(
        before.patches_f32(0),
        after.patches_f32(0),
        "kept as they were"
    );
}

#[test]
fn mixed_folder_of_two_scenes_gives_two_components_and_no_cross_pair() {
    let d = tempfile::tempdir().unwrap();
    for (scene, prefix) in [("sacre_coeur", "sc_"), ("fountain", "fo_")] {
        let src = fixture(scene);
        for n in images_in(&src) {
            std::fs::copy(
                Path::new(&src).join(&n),
                d.path().join(format!("{prefix}{n}")),
            )
            .unwrap();
        }
    }
    // One photo of an unrelated scene: an outlier for the scene labels.
    let drone = fixture("drone_gps");
    let lone = images_in(&drone).into_iter().next().unwrap();
    std::fs::copy(Path::new(&drone).join(&lone), d.path().join("xx_lone.jpg")).unwrap();
    let out = tempfile::tempdir().unwrap();
    let pairs = out.path().join("pairs.txt");
    let report = out.path().join("r.json");
    let scenes_csv = out.path().join("scenes.csv");
    ok(&[
        "pairs",
        d.path().to_str().unwrap(),
        "--out",
        pairs.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
        "--scenes",
        scenes_csv.to_str().unwrap(),
        "-q",
    ]);
    // Scene labels: one id per set, the outlier unlabelled, every photo listed once.
    let text = std::fs::read_to_string(&scenes_csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some("image,scene"));
    let rows: HashMap<&str, &str> = lines.map(|l| l.split_once(',').unwrap()).collect();
    assert_eq!(rows.len(), 22);
    assert_eq!(rows["xx_lone.jpg"], "", "the unrelated photo is an outlier");
    for prefix in ["sc_", "fo_"] {
        let ids: BTreeSet<&str> = rows
            .iter()
            .filter(|(n, _)| n.starts_with(prefix))
            .map(|(_, s)| *s)
            .collect();
        assert_eq!(ids.len(), 1, "{prefix}: {ids:?}");
        assert!(
            ids.iter().all(|s| s.starts_with("scene_")),
            "{prefix}: {ids:?}"
        );
    }
    assert_eq!(rows["fo_0000.jpg"], "scene_0", "the larger set is scene_0");
    for (a, b) in read_pairs(&pairs) {
        assert_eq!(a[..3], b[..3], "cross-scene pair {a} {b}");
    }
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let scenes = r["scenes"].as_array().unwrap();
    assert_eq!(scenes.len(), 2, "{:#}", r["scenes"]);
    assert_eq!(r["scene_labels"]["scenes"], 2);
    assert_eq!(
        r["scene_labels"]["outliers"],
        serde_json::json!(["xx_lone.jpg"])
    );
    for s in scenes {
        let imgs = s["images"].as_array().unwrap();
        let p0 = &imgs[0].as_str().unwrap()[..3];
        assert!(
            imgs.iter().all(|n| n.as_str().unwrap().starts_with(p0)),
            "mixed scene {s}"
        );
    }
}

#[test]
fn odd_but_valid_images_are_indexed_and_paired_without_skips() {
    let d = tempfile::tempdir().unwrap();
    let src = fixture("sacre_coeur");
    let good: Vec<String> = images_in(&src).into_iter().take(5).collect();
    for n in &good[..4] {
        std::fs::copy(Path::new(&src).join(n), d.path().join(n)).unwrap();
    }
    // A directory whose name looks like an image is searched, not decoded.
    std::fs::create_dir(d.path().join("album.jpg")).unwrap();
    std::fs::copy(
        Path::new(&src).join(&good[4]),
        d.path().join("album.jpg").join(&good[4]),
    )
    .unwrap();
    for f in ["cmyk.jpg", "exif_rot6.jpg"] {
        std::fs::copy(root().join("fixtures/odd").join(f), d.path().join(f)).unwrap();
    }
    let base = image::open(Path::new(&src).join(&good[0])).unwrap();
    base.resize(300, 300, image::imageops::FilterType::Triangle)
        .into_rgb16()
        .save(d.path().join("deep16.png"))
        .unwrap();
    base.into_luma8().save(d.path().join("gray.png")).unwrap();
    image::RgbImage::from_pixel(1, 1, image::Rgb([200, 10, 10]))
        .save(d.path().join("dot.png"))
        .unwrap();
    let out = tempfile::tempdir().unwrap();
    let pairs = out.path().join("pairs.txt");
    let report = out.path().join("r.json");
    let o = ok(&[
        "pairs",
        d.path().to_str().unwrap(),
        "--out",
        pairs.to_str().unwrap(),
        "--report",
        report.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["images"], 10, "{err}");
    assert_eq!(r["skipped_images"].as_array().unwrap().len(), 0, "{err}");
    let mut seen: BTreeSet<String> = r["singletons"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().to_string())
        .collect();
    for s in r["scenes"].as_array().unwrap() {
        for n in s["images"].as_array().unwrap() {
            seen.insert(n.as_str().unwrap().to_string());
        }
    }
    assert!(seen.contains(&format!("album.jpg/{}", good[4])), "{seen:?}");
    assert!(
        seen.contains("dot.png") && seen.contains("deep16.png"),
        "{seen:?}"
    );
    assert_eq!(seen.len(), 10, "{seen:?}");
}

#[test]
fn killed_index_run_keeps_the_old_index_and_resumes_where_it_stopped() {
    let d = tempfile::tempdir().unwrap();
    let mut names = Vec::new();
    for scene in ["sacre_coeur", "fountain"] {
        let src = fixture(scene);
        for n in images_in(&src) {
            let name = format!("{scene}_{n}");
            std::fs::copy(Path::new(&src).join(&n), d.path().join(&name)).unwrap();
            names.push(name);
        }
    }
    let out = tempfile::tempdir().unwrap();
    let idx = out.path().join("i.vopi");
    // An older index at --out (3 images) that a crash must not touch.
    let old_dir = tempfile::tempdir().unwrap();
    for n in &names[..3] {
        std::fs::copy(d.path().join(n), old_dir.path().join(n)).unwrap();
    }
    ok(&[
        "index",
        old_dir.path().to_str().unwrap(),
        "--out",
        idx.to_str().unwrap(),
        "-q",
    ]);
    let old_bytes = std::fs::read(&idx).unwrap();
    let partial = out.path().join("i.vopi.partial");
    let mut child = common::command([
        "index",
        d.path().to_str().unwrap(),
        "--out",
        idx.to_str().unwrap(),
        "--checkpoint-every",
        "4",
        "--threads",
        "1",
        "-q",
    ])
    .spawn()
    .unwrap();
    let start = std::time::Instant::now();
    while !partial.exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "finished before the first checkpoint"
        );
        // A hang guard, not a speed check: the first checkpoint comes after 4 photos.
        assert!(
            start.elapsed().as_secs() < 600,
            "no checkpoint written in 10 min"
        );
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL: no cleanup code runs
    child.wait().unwrap();
    assert_eq!(
        std::fs::read(&idx).unwrap(),
        old_bytes,
        "old index changed by a killed run"
    );
    // Resume: the checkpoint's images are not embedded again.
    let o = ok(&[
        "index",
        d.path().to_str().unwrap(),
        "--out",
        idx.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    let done: usize = err
        .split("resuming from ")
        .nth(1)
        .and_then(|r| r.split(" (").nth(1))
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no resume message in:\n{err}"));
    assert!(
        done >= 4 && done < names.len(),
        "{done} images done at the kill"
    );
    assert!(
        err.contains(&format!(
            "indexed {} images ({} new",
            names.len(),
            names.len() - done
        )),
        "{err}"
    );
    assert!(!partial.exists());
    // Same file as indexing everything in one go.
    let fresh = out.path().join("fresh.vopi");
    ok(&[
        "index",
        d.path().to_str().unwrap(),
        "--out",
        fresh.to_str().unwrap(),
        "-q",
    ]);
    assert_eq!(std::fs::read(&idx).unwrap(), std::fs::read(&fresh).unwrap());
}

#[test]
fn bad_pairs_files_are_one_line_errors_naming_file_and_line() {
    let d = tempfile::tempdir().unwrap();
    let src = fixture("fountain");
    let cases: [(&str, String, &str); 3] = [
        (
            "unknown.txt",
            "0000.jpg nothere.jpg\n".to_string(),
            "nothere.jpg",
        ),
        (
            "single.txt",
            "0000.jpg 0001.jpg\n0002.jpg\n".to_string(),
            "single.txt:2",
        ),
        (
            "huge.txt",
            format!("0000.jpg {}\n", "x".repeat(100_000)),
            "huge.txt:1",
        ),
    ];
    for (name, text, needle) in cases {
        let p = d.path().join(name);
        std::fs::write(&p, text).unwrap();
        let out = d.path().join(format!("{name}.pairs"));
        let o = vop([
            "graph",
            p.to_str().unwrap(),
            "--images",
            &src,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(1), "{name}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains(needle) && err.trim().lines().count() == 1,
            "{name}: {err}"
        );
        assert!(!out.exists(), "{name}: output written despite the error");
    }
}

#[test]
fn map_weights_are_stored_by_index_and_used_or_refused_by_retrieve() {
    let d = tempfile::tempdir().unwrap();
    let set = fixture("sacre_coeur");
    let p = |n: &str| d.path().join(n).display().to_string();
    // 10 images, sample 100: every other image, so the stored weights equal query-time TF-IDF.
    ok(&[
        "index",
        &set,
        "--out",
        &p("m.vopi"),
        "--embedder",
        "grad",
        "--map-weights",
    ]);
    let idx = vop_score::index::Index::open(Path::new(&p("m.vopi"))).unwrap();
    let w = idx
        .header()
        .map_weights
        .as_ref()
        .expect("map weights stored");
    assert_eq!(w.bits.len(), idx.len() * 256);
    ok(&[
        "retrieve",
        &p("m.vopi"),
        "--out",
        &p("map.txt"),
        "--tfidf",
        "map",
    ]);
    ok(&[
        "retrieve",
        &p("m.vopi"),
        "--out",
        &p("on.txt"),
        "--tfidf",
        "on",
    ]);
    let ranks = |f: &str| -> Vec<String> {
        std::fs::read_to_string(p(f))
            .unwrap()
            .lines()
            .filter(|l| !l.starts_with('#'))
            .map(|l| {
                let v: Vec<&str> = l.split_whitespace().collect();
                format!("{} {} {}", v[0], v[1], v[3])
            })
            .collect()
    };
    assert_eq!(ranks("map.txt"), ranks("on.txt"));
    // Another ε than the one the weights were counted at: refused, naming the fix.
    let o = vop([
        "retrieve",
        &p("m.vopi"),
        "--out",
        &p("x.txt"),
        "--tfidf",
        "map",
        "--epsilon",
        "0.3",
    ]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--map-weights"));
    assert!(!Path::new(&p("x.txt")).exists());
}

#[test]
fn a_feature_budget_and_positions_read_once_change_nothing_but_the_cost() {
    let d = tempfile::tempdir().unwrap();
    let set = fixture("drone_gps");
    let p = |n: &str| d.path().join(n).display().to_string();
    let spill = d.path().join("spill");
    std::fs::create_dir(&spill).unwrap();
    // `vop ARGS… EXTRA…` with the outputs named TAG.EXT in the test's folder.
    let line = |args: &[&str], tag: &str, outs: &[(&str, &str)], extra: &[&str]| {
        let mut v: Vec<String> = args.iter().map(ToString::to_string).collect();
        for (flag, ext) in outs {
            v.push((*flag).to_string());
            v.push(p(&format!("{tag}.{ext}")));
        }
        v.extend(extra.iter().map(ToString::to_string));
        v
    };
    let run = |tag: &str, extra: &[&str]| {
        let outs = [
            ("--out", "txt"),
            ("--report", "json"),
            ("--save-geometry", "geom"),
            ("--save-candidates", "cand"),
        ];
        let o = ok(&line(&["pairs", &set, "-v"], tag, &outs, extra));
        let bytes =
            ["txt", "json", "geom"].map(|e| std::fs::read(p(&format!("{tag}.{e}"))).unwrap());
        (bytes, String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let whole_index = p("whole.vopi");
    let (whole, log) = run("whole", &["--save-index", &whole_index]);
    assert!(
        !log.contains("spilled") && !log.contains("memory-mapped"),
        "the default budgets hold 4 photos: {log}"
    );
    // No memory at all for features or the verifications' matches: each is written once and
    // read back whenever needed.
    let (bounded, log) = run(
        "bounded",
        &[
            "--feature-memory",
            "0",
            "--verification-memory",
            "0",
            "--spill-dir",
            spill.to_str().unwrap(),
        ],
    );
    assert!(log.contains("images spilled"), "{log}");
    assert!(
        log.contains("verifications: past 0 MiB"),
        "the matches went to disk: {log}"
    );
    assert!(whole == bounded, "a budget changed the outputs");
    assert_eq!(
        std::fs::read_dir(&spill).unwrap().count(),
        0,
        "the spill folder goes with the run"
    );
    // No memory for the index: it is written as it is embedded and memory-mapped, in a
    // temporary folder that goes with the run, or in --save-index, the file the in-memory
    // index is saved as.
    let (mapped, log) = run(
        "mapped",
        &[
            "--index-memory",
            "0",
            "--spill-dir",
            spill.to_str().unwrap(),
        ],
    );
    assert!(log.contains("memory-mapped"), "{log}");
    assert!(whole == mapped, "a mapped index changed the outputs");
    assert_eq!(std::fs::read_dir(&spill).unwrap().count(), 0);
    let kept_index = p("kept.vopi");
    let (kept, log) = run(
        "kept",
        &["--index-memory", "0", "--save-index", &kept_index],
    );
    assert!(log.contains("memory-mapped"), "{log}");
    assert!(whole == kept, "a mapped index changed the outputs");
    assert!(
        std::fs::read(&whole_index).unwrap() == std::fs::read(&kept_index).unwrap(),
        "the index built on disk is not the in-memory one's file"
    );

    // Positions read once into a file give the graph the run's positions (the drones' EXIF GPS).
    let cands = p("whole.cand");
    ok(&[
        "positions",
        &cands,
        "--images",
        &set,
        "--out",
        &p("pos.json"),
    ]);
    let pos: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(p("pos.json")).unwrap()).unwrap();
    assert_eq!(pos["format"], "vop-positions");
    assert!(pos["photos"]
        .as_array()
        .unwrap()
        .iter()
        .all(|x| x["source"] == "exif"));
    let graph = |tag: &str, extra: &[&str]| {
        let outs = [("--out", "txt"), ("--report", "json")];
        ok(&line(
            &["graph", &cands, "--images", &set, "-q"],
            tag,
            &outs,
            extra,
        ));
        [
            std::fs::read(p(&format!("{tag}.txt"))).unwrap(),
            std::fs::read(p(&format!("{tag}.json"))).unwrap(),
        ]
    };
    let from_photos = graph("g_photos", &[]);
    let from_file = graph("g_file", &["--positions", &p("pos.json")]);
    assert!(
        from_photos == from_file,
        "positions from the file changed the graph"
    );
    let report: serde_json::Value = serde_json::from_slice(&from_file[1]).unwrap();
    assert!(report["spatial"].is_object(), "positions were used");
    // A positions file of other photos is refused, naming it.
    std::fs::write(
        p("pos_bad.json"),
        b"{\"format\": \"vop-positions\", \"version\": 1, \"photos\": []}",
    )
    .unwrap();
    refused(
        &[
            "graph",
            &cands,
            "--images",
            &set,
            "--out",
            &p("x.txt"),
            "--positions",
            &p("pos_bad.json"),
        ],
        "pos_bad.json",
    );
}
