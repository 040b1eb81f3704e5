//! `vop-bench`: timings of vop's hot paths, each next to a baseline measured in the same run,
//! written as markdown tables (docs/benchmarks.md). Not part of the product (`publish = false`):
//! the `vop` binary carries no benchmark code. Synthetic data comes from the generators the tests
//! use (`vop_score::synthetic`, `vop_graph::synthetic`), seeded.
//!
//! ```sh
//! cargo run --release -p vop-bench -- hot --images fixtures/sacre_coeur --model fixtures/tiny_vit.onnx
//! cargo run --release -p vop-bench -- scale --scale 1000,5000,20000 --queries 200
//! cargo run --release -p vop-bench -- spatial
//! cargo run --release -p vop-bench -- extract --images ../shared/data/opensfm_lund/images
//! ```

use anyhow::{Context, Result};
use clap::{Args, Parser, Subcommand};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

/// vop's benchmarks.
#[derive(Debug, Parser)]
#[command(name = "vop-bench")]
struct Cli {
    #[command(subcommand)]
    what: What,
}

#[derive(Debug, Subcommand)]
enum What {
    /// Retrieval, verification, feature and builder timings on synthetic data (and real photos
    /// with --images).
    Hot(HotArgs),
    /// Time and peak memory of retrieval against on-disk indexes of growing size.
    Scale(ScaleArgs),
    /// Spatial-neighbour search on photo positions: kiddo's k-d tree against brute force.
    Spatial(OutArgs),
    /// Per-photo feature work on real photos, one core: two passes against one, words, embedding.
    Extract(extract::ExtractArgs),
    /// Descriptor nearest neighbours at 2 048² and 8 192²: the fused pass against nalgebra's GEMM.
    Matching(matching::MatchingArgs),
    /// Listing a photo folder in content order against name order.
    Discovery(discovery::DiscoveryArgs),
}

mod builder;
mod discovery;
mod extract;
mod matching;
mod photos;
mod retrieval;
mod scale;
mod spatial;
mod verification;

/// Where a benchmark writes its markdown.
#[derive(Debug, Args)]
pub struct OutArgs {
    /// Markdown file to write the results to (printed to stdout as well).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct HotArgs {
    #[command(flatten)]
    out: OutArgs,
    /// Real image folder for the embedding and feature timings (optional).
    #[arg(long)]
    images: Option<PathBuf>,
    /// Database sizes for the all-vs-all retrieval timings.
    #[arg(long, value_delimiter = ',', default_value = "1000,5000")]
    sizes: Vec<usize>,
    /// Patch dimension of the synthetic embeddings.
    #[arg(long, default_value_t = 256)]
    dim: usize,
    /// Queries timed per configuration.
    #[arg(long, default_value_t = 20)]
    queries: usize,
    /// ONNX model to time (e.g. fixtures/tiny_vit.onnx; needs ORT_DYLIB_PATH).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Only the retrieval sections (rerank, f16 conversion, all-vs-all): for side-by-side runs
    /// of the search kernels.
    #[arg(long)]
    retrieval_only: bool,
    /// A real index (`vop index` output) to time the dense and sparse kernels on, every image a
    /// query against all others (optional).
    #[arg(long)]
    real_index: Option<PathBuf>,
}

#[derive(Debug, Args)]
struct ScaleArgs {
    #[command(flatten)]
    out: OutArgs,
    /// Index sizes to write to disk (streaming), memory-map and retrieve against with prefilter 100.
    #[arg(long, value_delimiter = ',', default_value = "1000,5000,20000")]
    scale: Vec<usize>,
    /// Patch dimension of the synthetic embeddings.
    #[arg(long, default_value_t = 256)]
    dim: usize,
    /// Queries timed per size.
    #[arg(long, default_value_t = 200)]
    queries: usize,
    /// Folder for the index files (kept, so a re-run skips writing them).
    #[arg(long, default_value = "target/vop-bench-scale")]
    scale_dir: PathBuf,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let (md, out) = match &cli.what {
        What::Hot(a) => (hot(a)?, &a.out),
        What::Scale(a) => (scale::run_scale(a)?, &a.out),
        What::Spatial(a) => (spatial::spatial()?, a),
        What::Extract(a) => (extract::run(a)?, &a.out),
        What::Matching(a) => (matching::run(a)?, &a.out),
        What::Discovery(a) => (discovery::run(a)?, &a.out),
    };
    print!("{md}");
    if let Some(p) = &out.out {
        vop_io::atomic::write_string_atomic(p, &md)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    Ok(())
}

/// Outliers' offset in the modelled ratio order: the best tenth of the matches then holds about
/// 1.5× the overall inlier share, as the real pairs measured below show (84 % against 55 %).
const MODELLED_OUTLIER_OFFSET: f64 = 0.07;

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Current and peak resident set size of this process in MiB (Linux `/proc/self/status`), and
/// the current split into anonymous memory and file-backed (mapped index) pages.
fn rss_mib() -> (f64, f64, f64, f64) {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |k: &str| {
        s.lines()
            .find(|l| l.starts_with(k))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    };
    (
        field("VmRSS:"),
        field("VmHWM:"),
        field("RssAnon:"),
        field("RssFile:"),
    )
}

/// Resets the peak-RSS counter (Linux ≥ 4.0: writing 5 to clear_refs), so each size reports its
/// own peak.
fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The standard benchmarks.
fn hot(c: &HotArgs) -> Result<String> {
    let mut md = String::new();
    let threads = rayon::current_num_threads();
    writeln!(md, "Measured by `vop-bench hot` ({threads} threads), D = {}, ε = 0.5 on clustered synthetic unit embeddings unless noted.\n", c.dim)?;

    retrieval::section(&mut md, c)?;
    if c.retrieval_only {
        return Ok(md);
    }
    verification::section(&mut md)?;
    photos::section(&mut md, c, threads)?;
    builder::section(&mut md)?;
    Ok(md)
}
