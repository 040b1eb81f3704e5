//! Command-line definition (clap): the global flags and one sub-command per pipeline request.
//! Every other flag is a field of a `vop_pipeline` request or setting, whose doc comment is its
//! help text (default, and why one would change it).

use clap::{Args, Parser};

/// vop — choose which image pairs an SfM pipeline should match.
///
/// Predicts overlapping image pairs from patch embeddings (VOP: global prefilter + patch radius
/// voting with TF-IDF), then verifies only the edges that grow the pose graph (RANSAC only where an
/// edge joins two components). Writes pairs files for COLMAP `matches_importer` and hloc, a COLMAP
/// database, a JSON report and a rerun recording.
#[derive(Debug, Parser)]
#[command(name = "vop", version, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    #[command(flatten)]
    pub global: GlobalArgs,
}

#[derive(Debug, Args)]
pub struct GlobalArgs {
    /// Seed for every random choice (ε sampling, visiting order, RANSAC). Same input + seed → same output.
    #[arg(long, global = true, default_value_t = 0)]
    pub seed: u64,
    /// Worker threads (0 = all cores). Results do not depend on it.
    #[arg(long, global = true, default_value_t = 0)]
    pub threads: usize,
    /// Print only errors (no progress bars, no summary).
    #[arg(short, long, global = true)]
    pub quiet: bool,
    /// More log output (-v info, -vv debug, -vvv trace); RUST_LOG overrides.
    #[arg(short, long, global = true, action = clap::ArgAction::Count)]
    pub verbose: u8,
}

/// The sub-commands: vop-pipeline's [`Command`], whose variants' doc comments are their help, so
/// the binary and the Python package dispatch the same requests.
pub use vop_pipeline::Command;

#[cfg(test)]
mod tests {
    use super::*;
    use clap::ValueEnum;
    use serde::de::DeserializeOwned;
    use serde::Serialize;
    use vop_pipeline::requests::from_json;

    fn parsed(args: &[&str]) -> Command {
        Cli::try_parse_from(std::iter::once("vop").chain(args.iter().copied()))
            .unwrap()
            .command
    }

    fn keywords<T: DeserializeOwned + Serialize>(v: &serde_json::Value) -> T {
        from_json("test", v).unwrap()
    }

    /// The defaults a command line leaves are those the Python package's keyword arguments
    /// leave: one request type, two parsers, the same values.
    #[test]
    fn flags_and_keywords_default_alike() {
        use serde_json::json;
        let cases: Vec<(Command, Command)> = vec![
            (
                parsed(&["index", "img", "--out", "i.vopi"]),
                Command::Index(keywords(&json!({"image_dir": "img", "out": "i.vopi"}))),
            ),
            (
                parsed(&["vocab", "img", "--out", "v.json"]),
                Command::Vocab(keywords(&json!({"image_dir": "img", "out": "v.json"}))),
            ),
            (
                parsed(&["merge", "a", "b", "--out", "m"]),
                Command::Merge(keywords(&json!({"shards": ["a", "b"], "out": "m"}))),
            ),
            (
                parsed(&["retrieve", "i.vopi", "--out", "c.txt"]),
                Command::Retrieve(keywords(&json!({"index": "i.vopi", "out": "c.txt"}))),
            ),
            (
                parsed(&["graph", "c.txt", "--images", "img", "--out", "p.txt"]),
                Command::Graph(keywords(
                    &json!({"candidates": "c.txt", "images": "img", "out": "p.txt"}),
                )),
            ),
            (
                parsed(&["pairs", "img", "--out", "p.txt"]),
                Command::Pairs(keywords(&json!({"image_dir": "img", "out": "p.txt"}))),
            ),
            (
                parsed(&[
                    "verify", "c.txt", "--images", "img", "--pairs", "q.txt", "--out", "v.jsonl",
                ]),
                Command::Verify(keywords(&json!({
                    "candidates": "c.txt", "images": "img", "pairs": "q.txt", "out": "v.jsonl"
                }))),
            ),
            (
                parsed(&["features", "img"]),
                Command::Features(keywords(&json!({"image_dir": "img"}))),
            ),
        ];
        for (flags, kw) in cases {
            assert_eq!(format!("{flags:?}"), format!("{kw:?}"));
        }
        // And a value given both ways lands in the same field.
        let Command::Pairs(p) = parsed(&["pairs", "img", "--out", "p", "--min-inliers", "30"])
        else {
            unreachable!()
        };
        let k: vop_pipeline::PairsRequest =
            keywords(&json!({"image_dir": "img", "out": "p", "min_inliers": 30}));
        assert_eq!(p, k);
    }

    #[test]
    fn keywords_refuse_what_flags_refuse() {
        use serde_json::json;
        let unknown = from_json::<vop_pipeline::PairsRequest>(
            "vop.pairs",
            &json!({"image_dir": "img", "out": "p", "min_inlier": 30}),
        );
        assert!(unknown
            .unwrap_err()
            .to_string()
            .contains("unknown option \"min_inlier\""));
        let wrong = from_json::<vop_pipeline::PairsRequest>(
            "vop.pairs",
            &json!({"image_dir": "img", "out": "p", "gps": "sometimes"}),
        );
        let why = wrong.unwrap_err().to_string();
        assert!(
            why.contains("option \"gps\"") && why.contains("sometimes"),
            "{why}"
        );
        // False is a value, not an omission.
        let p: vop_pipeline::PairsRequest =
            keywords(&json!({"image_dir": "img", "out": "p", "paper": false, "no_tfidf": true}));
        assert!(!p.graph.paper && p.retrieve.no_tfidf);
    }

    fn same_names<T: ValueEnum + Serialize + std::fmt::Debug>() {
        for v in T::value_variants() {
            let flag = v.to_possible_value().unwrap().get_name().to_string();
            let keyword = serde_json::to_value(v).unwrap();
            assert_eq!(keyword, serde_json::json!(flag), "{v:?}");
        }
    }

    /// Every choice is spelt the same on the command line and as a keyword value.
    #[test]
    fn choices_are_spelt_alike() {
        same_names::<vop_pipeline::settings::EmbedderKind>();
        same_names::<vop_score::vote::VoteMode>();
        same_names::<vop_score::retrieve::Tfidf>();
        same_names::<vop_score::retrieve::EpsilonEstimate>();
        same_names::<vop_score::retrieve::TfidfFallback>();
        same_names::<vop_score::retrieve::SearchKind>();
        same_names::<vop_score::retrieve::Method>();
        same_names::<vop_score::bow::BowFeatures>();
        same_names::<vop_score::gps::GpsMode>();
        same_names::<vop_score::pairs_file::PairFormat>();
        same_names::<vop_export::pairs::PairSelection>();
        same_names::<vop_export::viewer::RerunLevel>();
        same_names::<vop_graph::builder::VisitOrder>();
        same_names::<vop_graph::builder::Densify>();
        same_names::<vop_graph::verify::VerifierKind>();
    }
}
