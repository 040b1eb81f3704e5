//! `vop pairs` from Rust: the request the command line builds from its flags, run in-process,
//! with its typed outcome.
//!
//! `cargo run --release -p vop-pipeline --example pipeline -- fixtures/sacre_coeur pairs.txt`

use std::path::PathBuf;
use vop_io::NoProgress;
use vop_pipeline::graph::GraphOutcome;
use vop_pipeline::settings::{EmbedSettings, GraphSettings, RetrieveSettings};
use vop_pipeline::{PairsRequest, Run};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let request = PairsRequest {
        image_dir: PathBuf::from(args.get(1).map_or("fixtures/sacre_coeur", String::as_str)),
        out: PathBuf::from(args.get(2).map_or("pairs.txt", String::as_str)),
        save_index: None,
        save_candidates: None,
        index_memory: None,
        embed: EmbedSettings::default(),
        // `--top-k 5`; every other setting is the command line's default.
        retrieve: RetrieveSettings {
            top_k: 5,
            ..Default::default()
        },
        graph: GraphSettings::default(),
    };
    let run = Run {
        seed: 0,
        progress: &NoProgress,
    };
    let outcome = vop_pipeline::pairs(&request, run)?;
    if let GraphOutcome::Built(b) = &outcome.graph {
        println!(
            "{} images → {} components, {} RANSACs; {} pairs → {}",
            outcome.images,
            b.build.stats.components,
            b.build.stats.ransac_runs,
            b.written,
            b.out.display()
        );
    }
    Ok(())
}
