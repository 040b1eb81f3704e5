//! Feeding COLMAP: writes the selected pairs and a complete COLMAP database, then prints the two
//! ways to continue (matches_importer on your own features, or the mapper directly on vop's).
//!
//! `cargo run --release -p vop-cli --example feed_colmap -- fixtures/sacre_coeur out/`

use std::path::PathBuf;
use vop_export::colmap_db::{create_database, DbImage};
use vop_export::pairs::{write_pairs, PairFormat};
use vop_graph::builder::{build, BuilderConfig};
use vop_graph::verify::{BuiltinVerifier, Verifier, VerifyConfig};
use vop_score::builtin::BuiltinEmbedder;
use vop_score::embed::Embedder;
use vop_score::image_io::{discover_images, DiscoverOptions};
use vop_score::index::{embed_images, Index};
use vop_score::retrieve::{retrieve, RetrieveConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(args.get(1).map_or("fixtures/sacre_coeur", String::as_str));
    let out = PathBuf::from(args.get(2).map_or("out", String::as_str));
    std::fs::create_dir_all(&out)?;
    let found = discover_images(&dir, DiscoverOptions::default())?;
    let (images, embeddings, _) = embed_images(&BuiltinEmbedder, &found.images, &|_| {})?;
    let index = Index::from_embeddings(BuiltinEmbedder.id(), images, &embeddings)?;
    let cfg = RetrieveConfig {
        epsilon_quantile: 0.9,
        ..Default::default()
    };
    let cands = retrieve(&index, &cfg, None, &|| {})?.candidates;
    let verifier = BuiltinVerifier::new(
        cands.names.iter().map(|n| dir.join(n)).collect(),
        None,
        VerifyConfig::default(),
    );
    let graph = build(
        &cands,
        &verifier,
        &BuilderConfig {
            extra: 1,
            ..BuilderConfig::paper(0)
        },
    );

    let pairs_file = out.join("pairs.txt");
    let pairs: Vec<_> = graph.edges().map(|e| (e.a, e.b)).collect();
    write_pairs(&pairs_file, &cands.names, &pairs, PairFormat::Colmap)?;
    let db = out.join("database.db");
    let imgs: Vec<DbImage> = index
        .images()
        .iter()
        .map(|i| DbImage {
            name: i.name.clone(),
            width: i.width,
            height: i.height,
            focal_px: i.focal_px,
        })
        .collect();
    let summary = create_database(&db, &imgs, &|i| verifier.keypoints(i), &graph)?;
    println!(
        "wrote {} and {} ({} images, {} geometries)",
        pairs_file.display(),
        db.display(),
        summary.images,
        summary.geometries
    );
    println!("with your own features:  colmap matches_importer --database_path YOUR.db --match_list_path {} --match_type pairs", pairs_file.display());
    println!("with vop's features:     colmap mapper --database_path {} --image_path {} --output_path sparse", db.display(), dir.display());
    Ok(())
}
