//! The three crates as a library: images → index → candidates → verified graph → pairs file.
//!
//! `cargo run --release -p vop-cli --example library -- fixtures/sacre_coeur pairs.txt`

use std::path::PathBuf;
use vop_graph::builder::{build, BuilderConfig};
use vop_graph::verify::{BuiltinVerifier, VerifyConfig};
use vop_score::builtin::BuiltinEmbedder;
use vop_score::embed::Embedder;
use vop_score::image_io::{discover_images, DiscoverOptions};
use vop_score::index::{embed_images, Index};
use vop_score::retrieve::{retrieve, RetrieveConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(args.get(1).map_or("fixtures/sacre_coeur", String::as_str));
    let out = PathBuf::from(args.get(2).map_or("pairs.txt", String::as_str));

    // 1. Images → 256 patch embeddings + a global descriptor each, in an index.
    let found = discover_images(&dir, DiscoverOptions::default())?;
    let embedder = BuiltinEmbedder;
    let (images, embeddings, skipped) = embed_images(&embedder, &found.images, &|_| {})?;
    for s in &skipped {
        eprintln!("skipped {}: {}", s.name, s.reason);
    }
    let index = Index::from_embeddings(embedder.id(), images, &embeddings)?;

    // 2. Index → ranked candidates (prefilter, radius voting, TF-IDF).
    let cfg = RetrieveConfig {
        epsilon_quantile: 0.9,
        ..Default::default()
    };
    let candidates = retrieve(&index, &cfg, None, &|| {})?.candidates;

    // 3. Candidates → verified pose graph: RANSAC only where an edge joins two components.
    let paths = candidates.names.iter().map(|n| dir.join(n)).collect();
    let verifier = BuiltinVerifier::new(paths, None, VerifyConfig::default());
    let graph = build(
        &candidates,
        &verifier,
        &BuilderConfig {
            extra: 1,
            ..BuilderConfig::paper(0)
        },
    );

    // 4. Graph → COLMAP pairs file.
    let pairs: Vec<_> = graph.edges().map(|e| (e.a, e.b)).collect();
    let n = vop_export::pairs::write_pairs(
        &out,
        &candidates.names,
        &pairs,
        vop_export::pairs::PairFormat::Colmap,
    )?;
    let s = &graph.stats;
    println!(
        "{} images → {} components; {} RANSACs instead of {}; {n} pairs → {}",
        index.len(),
        s.components,
        s.ransac_runs + s.densify_ransacs,
        s.naive_ransacs,
        out.display()
    );
    Ok(())
}
