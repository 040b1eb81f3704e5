//! The crates as a library, with the same defaults as the `vop` command and no policy copied:
//! images → index → candidates → verified graph → pairs file.
//!
//! `cargo run --release -p vop-pipeline --example library -- fixtures/sacre_coeur pairs.txt`

use std::path::PathBuf;
use std::sync::Arc;
use vop_export::pairs::{export, PairSelection};
use vop_features::FeatureMemo;
use vop_graph::builder::{build, BuilderConfig};
use vop_graph::verify::{BuiltinVerifier, VerifyConfig};
use vop_io::NoProgress;
use vop_score::indexer::{index_folder, IndexOptions};
use vop_score::pairs_file::PairFormat;
use vop_score::retrieve::{retrieve, RetrieveOptions};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(args.get(1).map_or("fixtures/sacre_coeur", String::as_str));
    let out = PathBuf::from(args.get(2).map_or("pairs.txt", String::as_str));
    let seed = 0;

    // 1. Images → 256 patch embeddings + a global descriptor each (the default bag-of-words
    //    embedder, its vocabulary learned from the folder), extracting the verifier's features
    //    for step 3 in the same pass.
    let memo = Arc::new(FeatureMemo::handing_over(VerifyConfig::default().features));
    let opts = IndexOptions {
        seed,
        ..Default::default()
    };
    let indexed = index_folder(&dir, &opts, None, None, memo.clone(), &NoProgress)?;
    for s in &indexed.skipped {
        eprintln!("skipped {}", s.line());
    }
    let index = indexed.index;

    // 2. Index → ranked candidates; ε, TF-IDF and the prefilter chosen for this embedder.
    let cfg = RetrieveOptions {
        seed,
        ..Default::default()
    }
    .resolve(&index)?;
    let candidates = retrieve(&index, &cfg, None, &|| {})?.candidates;

    // 3. Candidates → verified pose graph: RANSAC only where an edge joins two components.
    let paths = candidates.names.iter().map(|n| dir.join(n)).collect();
    let focal = |n: &str| index.position(n).map(|i| index.images()[i].focal_px);
    let (verifier, _) = BuiltinVerifier::open(paths, None, VerifyConfig::default())?.with_memo(
        &candidates.names,
        memo,
        &focal,
    );
    let graph = build(&candidates, &verifier, &BuilderConfig::recommended(seed));

    // 4. Graph → COLMAP pairs file (forest + densification edges).
    let n = export(
        &out,
        &candidates,
        Some(&graph),
        PairSelection::VerifiedDensified,
        PairFormat::Colmap,
    )?;
    let s = &graph.stats;
    println!(
        "{} images → {} components; {} RANSACs instead of {}; {n} pairs → {}",
        index.len(),
        s.components,
        s.ransac_runs + s.densify_ransacs + s.init_ransacs,
        s.naive_ransacs,
        out.display()
    );
    Ok(())
}
