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
use rand::{Rng, SeedableRng};
use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;
use vop_graph::builder::{build, BuilderConfig};
use vop_graph::essential::EssentialEstimator;
use vop_graph::geometry::sampson_sq;
use vop_graph::ransac::{ransac, FundamentalEstimator, RansacConfig};
use vop_graph::synthetic::{ratio_ordered, two_view, SceneSpec};
use vop_graph::verify::{pair_seed, tentative_matches, ReplayVerifier};
use vop_score::candidates::{Candidate, CandidateList};
use vop_score::embed::{l2_normalise, Embedder};
use vop_score::gps::{spatial_neighbours, spatial_neighbours_brute};
use vop_score::index::Index;
use vop_score::preprocess::Layout;
use vop_score::retrieve::{rank_query, RetrieveConfig, SearchKind};
use vop_score::search::{BruteForce, BruteKernel, KdTree, RadiusSearch};
use vop_score::sparse::{image_stats, SparseGroups, SparseSearchQuery};
use vop_score::synthetic::{
    clustered_index, clustered_patches, embedder_id, images, sparse_clustered_index, unit_vectors,
};
use vop_score::PATCHES;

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
}

mod extract;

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
        What::Scale(a) => (run_scale(a)?, &a.out),
        What::Spatial(a) => (spatial()?, a),
        What::Extract(a) => (extract::run(a)?, &a.out),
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

/// RANSAC on the tentative matches of every pair of real photos, uniform vs PROSAC sampling
/// (F, 7-point, SPRT, matches sorted by ratio as the verifier does).
fn real_pair_ransac(md: &mut String, feats: &[vop_features::Features]) -> Result<()> {
    // The verifier's matching and order (PROSAC's: best ratio first) for both samplers.
    let sorted = vop_graph::verify::VerifyConfig::default();
    let uniform = RansacConfig {
        prosac: false,
        ..Default::default()
    };
    let prosac = RansacConfig::default();
    let (mut pairs, mut tentative, mut ms_u, mut ms_p, mut agree) = (0, 0, 0.0, 0.0, 0);
    let (mut in_u, mut in_p, mut it_u, mut it_p) = (0, 0, 0, 0);
    let (mut top_share, mut all_share, mut shares) = (0.0, 0.0, 0);
    for i in 0..feats.len() {
        for j in i + 1..feats.len() {
            let (m, a, b) = tentative_matches(&feats[i], &feats[j], &sorted);
            let est = FundamentalEstimator { a: &a, b: &b };
            let t = Instant::now();
            let cu = ransac(&est, &uniform, pair_seed(0, i, j));
            ms_u += ms(t);
            let t = Instant::now();
            let cp = ransac(&est, &prosac, pair_seed(0, i, j));
            ms_p += ms(t);
            let (nu, np) = (
                cu.as_ref().map_or(0, |c| c.inliers.len()),
                cp.as_ref().map_or(0, |c| c.inliers.len()),
            );
            pairs += 1;
            tentative += m.len();
            in_u += nu;
            in_p += np;
            it_u += cu.as_ref().map_or(0, |c| c.iterations);
            it_p += cp.as_ref().map_or(0, |c| c.iterations);
            agree += usize::from((nu > 15) == (np > 15));
            if let Some(c) = cu.filter(|_| nu > 15) {
                let top = m.len().div_ceil(10);
                top_share += c.inliers.iter().filter(|&&x| x < top).count() as f64 / top as f64;
                all_share += nu as f64 / m.len() as f64;
                shares += 1;
            }
        }
    }
    if pairs == 0 {
        return Ok(());
    }
    let p = f64::from(pairs);
    writeln!(md, "RANSAC on the real tentative matches of all {pairs} pairs of these photos (F, 7-point, SPRT; matches sorted by ratio): {:.0} tentative matches per pair; on the {shares} pairs with more than 15 inliers the best tenth of the matches by ratio holds {:.0} % inliers against {:.0} % over all matches.\n", tentative as f64 / p, 100.0 * top_share / f64::from(shares.max(1)), 100.0 * all_share / f64::from(shares.max(1)))?;
    writeln!(md, "| sampling | ms per pair | iterations | inliers per pair | accept (> 15) decisions equal to uniform |\n|---|---|---|---|---|")?;
    writeln!(
        md,
        "| uniform | {:.2} | {:.0} | {:.1} | – |",
        ms_u / p,
        it_u as f64 / p,
        in_u as f64 / p
    )?;
    writeln!(
        md,
        "| PROSAC (default) | {:.2} | {:.0} | {:.1} | {agree} of {pairs} |\n",
        ms_p / p,
        it_p as f64 / p,
        in_p as f64 / p
    )?;
    writeln!(
        md,
        "PROSAC is {:.1}× faster per pair on these real matches.\n",
        ms_u / ms_p.max(1e-9)
    )?;
    Ok(())
}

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

/// Writes an `n`-image synthetic index one image at a time (never all in memory).
fn write_synthetic_index(path: &std::path::Path, n: usize, dim: usize, seed: u64) -> Result<()> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let centres = unit_vectors(&mut rng, 512, dim);
    let spread = 0.7 / (dim as f32).sqrt();
    let header = vop_score::index::IndexHeader {
        format: "vop-index".into(),
        version: vop_score::index::FORMAT_VERSION,
        embedder: embedder_id("synthetic", dim, 64),
        images: images(n, "s", 640, 480),
        created_by: "vop-bench".into(),
        vocabulary: None,
        map_weights: None,
        imported: None,
    };
    let mut grng = rand_chacha::ChaCha8Rng::seed_from_u64(seed + 1);
    let globals = (0..n).map(move |_| unit_vectors(&mut grng, 1, 64).remove(0));
    let patches = (0..n).map(move |_| {
        let p = clustered_patches(&mut rng, &centres, spread);
        Ok(p.into_iter().map(half::f16::from_f32).collect())
    });
    vop_score::index::write_streaming(path, &header, patches, globals)?;
    Ok(())
}

/// The scale run: time and peak memory of all-vs-all retrieval against on-disk indexes.
fn run_scale(c: &ScaleArgs) -> Result<String> {
    let mut md = String::new();
    std::fs::create_dir_all(&c.scale_dir)
        .with_context(|| format!("cannot create {}", c.scale_dir.display()))?;
    let threads = rayon::current_num_threads();
    writeln!(md, "Measured by `vop-bench scale` ({threads} threads), D = {}, prefilter 100, ε = 0.5, synthetic clustered embeddings written to disk and memory-mapped; {} queries timed per size, all-vs-all extrapolated ×N. Peak RSS is the process's VmHWM, reset before opening each index.\n", c.dim, c.queries)?;
    writeln!(md, "| images | index file | write s | open + checksum s | prefilter brute ms/query | prefilter kiddo ms/query (build s) | rerank ms/query | all-vs-all s (×N) | peak RSS MiB | RSS after MiB (anonymous + file pages) |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|")?;
    for &n in &c.scale {
        let path = c.scale_dir.join(format!("synthetic_{n}_d{}.vopi", c.dim));
        let t = Instant::now();
        let wrote = if path.exists() && Index::open(&path).is_ok() {
            None
        } else {
            write_synthetic_index(&path, n, c.dim, 11)?;
            Some(t.elapsed().as_secs_f64())
        };
        let size_mb = std::fs::metadata(&path)?.len() as f64 / 1e6;
        reset_peak_rss();
        let t = Instant::now();
        let index = Index::open(&path)?;
        let open_s = t.elapsed().as_secs_f64();
        let q = c.queries.min(n);
        // Queries spread over the whole index.
        let qs: Vec<usize> = (0..q).map(|i| i * n / q).collect();
        let t = Instant::now();
        for &i in &qs {
            std::hint::black_box(vop_score::retrieve::shortlist(&index, i, 100, &|_| true));
        }
        let pre_brute = ms(t) / q as f64;
        let t = Instant::now();
        let pts: Vec<[f32; 64]> = (0..n)
            .map(|i| {
                let mut a = [0f32; 64];
                a.copy_from_slice(index.global(i));
                a
            })
            .collect();
        let tree = kiddo::ImmutableKdTree::<f32, 64>::new_from_slice(&pts);
        let build_s = t.elapsed().as_secs_f64();
        let kq = q.min(50);
        let t = Instant::now();
        for &i in qs.iter().take(kq) {
            std::hint::black_box(tree.nearest_n::<kiddo::SquaredEuclidean>(
                &pts[i],
                std::num::NonZero::<usize>::MIN.saturating_add(100),
            ));
        }
        let pre_kiddo = ms(t) / kq as f64;
        drop((tree, pts));
        let cfg = RetrieveConfig {
            prefilter: 100,
            epsilon: Some(0.5),
            search: SearchKind::Brute,
            ..Default::default()
        };
        let t = Instant::now();
        vop_score::retrieve::retrieve(&index, &cfg, Some(&qs), &|| {})?;
        let per = ms(t) / q as f64;
        let (now, peak, anon, file) = rss_mib();
        writeln!(
            md,
            "| {n} | {size_mb:.0} MB | {} | {open_s:.2} | {pre_brute:.2} | {pre_kiddo:.2} ({build_s:.2}) | {per:.1} | {:.0} | {peak:.0} | {now:.0} ({anon:.0} + {file:.0}) |",
            wrote.map_or("(reused)".into(), |w| format!("{w:.1}")),
            per * n as f64 / 1e3
        )?;
        eprintln!("scale {n}: done");
    }
    Ok(md)
}

/// How many neighbour counts kernel `a` gives equal to kernel `b`'s, of all (database image,
/// query patch) counts of `queries` against their shortlists: (equal, total).
fn counts_agreement(
    index: &Index,
    queries: &[usize],
    prefilter: usize,
    tau: f32,
    a: BruteKernel,
    b: BruteKernel,
) -> (usize, usize) {
    let (mut equal, mut total) = (0usize, 0usize);
    for &i in queries {
        let query = index.patches_f32(i);
        let shortlist: Vec<usize> = vop_score::retrieve::shortlist(index, i, prefilter, &|_| true)
            .into_iter()
            .map(|s| s.0)
            .collect();
        let sa = BruteForce::with_kernel(index, a).search(&query, &shortlist, tau);
        let sb = BruteForce::with_kernel(index, b).search(&query, &shortlist, tau);
        for (x, y) in sa.iter().zip(&sb) {
            for (s, t) in x.iter().zip(y) {
                total += 1;
                equal += usize::from(s.count == t.count);
            }
        }
    }
    (equal, total)
}

/// The standard benchmarks.
fn hot(c: &HotArgs) -> Result<String> {
    let mut md = String::new();
    let threads = rayon::current_num_threads();
    writeln!(md, "Measured by `vop-bench hot` ({threads} threads), D = {}, ε = 0.5 on clustered synthetic unit embeddings unless noted.\n", c.dim)?;

    // 1. Rerank one query: brute force vs kd-tree, per DB size and prefilter.
    writeln!(
        md,
        "### Rerank one query (prefilter → radius search → voting)\n"
    )?;
    writeln!(md, "| database | prefilter | blocked kernel ms/query (baseline) | f32 GEMM ms/query (default) | i16 ms/query | GEMM / i16 | blocked / GEMM | counts equal (i16 vs GEMM) | kdtree ms/query | kdtree build s | kdtree / GEMM |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|---|")?;
    for &(n, prefilter) in &[(500usize, 20usize), (5000, 100)] {
        let index = clustered_index(n, c.dim, 1);
        let cfg = RetrieveConfig {
            prefilter,
            top_k: 10,
            epsilon: Some(0.5),
            ..Default::default()
        };
        let q = c.queries.min(n);
        let time_brute = |kernel| {
            let brute = BruteForce::with_kernel(&index, kernel);
            let t = Instant::now();
            for i in 0..q {
                std::hint::black_box(rank_query(&index, &brute, i, &cfg, 0.5, &|_| true));
            }
            ms(t) / q as f64
        };
        let blocked_ms = time_brute(BruteKernel::Blocked);
        let g_ms = time_brute(BruteKernel::Gemm);
        let i_ms = time_brute(BruteKernel::Int16);
        // The integer kernel's neighbour counts against f32's, over every timed query.
        let queries: Vec<usize> = (0..q).collect();
        let (equal, total) = counts_agreement(
            &index,
            &queries,
            prefilter,
            0.5,
            BruteKernel::Int16,
            BruteKernel::Gemm,
        );
        let (k_ms, build_s) = if n <= 500 && KdTree::SUPPORTED_DIMS.contains(&c.dim) {
            let t = Instant::now();
            let tree = KdTree::build(&index)?;
            let build_s = t.elapsed().as_secs_f64();
            // The tree is far slower at these dimensions: a few queries suffice.
            let kq = q.min(3);
            let t = Instant::now();
            for i in 0..kq {
                std::hint::black_box(rank_query(&index, &tree, i, &cfg, 0.5, &|_| true));
            }
            (Some(ms(t) / kq as f64), Some(build_s))
        } else {
            (None, None)
        };
        let f = |v: Option<f64>, d: usize| {
            v.map_or(
                "not run (tree over all patches too large)".to_string(),
                |x| format!("{x:.d$}"),
            )
        };
        writeln!(
            md,
            "| {n} | {prefilter} | {blocked_ms:.1} | {g_ms:.1} | {i_ms:.1} | {:.2}× | {:.1}× | {equal} of {total} | {} | {} | {} |",
            g_ms / i_ms,
            blocked_ms / g_ms,
            f(k_ms, 1),
            f(build_s, 2),
            k_ms.map_or("–".into(), |k| format!("{:.1}×", k / g_ms))
        )?;
    }

    // 1b. Sparse (bag-of-words-like) patches: the dense GEMM against the sparse kernel.
    writeln!(
        md,
        "\n### Rerank one query, sparse patches (the bag-of-words embedder's kind)\n"
    )?;
    writeln!(md, "| database | non-zeros per patch (mean) | pair union per patch | prefilter | f32 GEMM ms/query | sparse ms/query | GEMM / sparse | auto ms/query | counts equal (sparse vs GEMM) | top-10 lists equal |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|---|---|")?;
    let sparse_row = |md: &mut String,
                      label: String,
                      index: &Index,
                      prefilter: usize,
                      queries: &[usize],
                      tau: f32|
     -> Result<()> {
        let cfg = RetrieveConfig {
            prefilter,
            top_k: 10,
            epsilon: Some(tau),
            ..Default::default()
        };
        let time = |kernel| {
            let brute = BruteForce::with_kernel(index, kernel);
            let t = Instant::now();
            let lists: Vec<_> = queries
                .iter()
                .map(|&i| std::hint::black_box(rank_query(index, &brute, i, &cfg, tau, &|_| true)))
                .collect();
            (ms(t) / queries.len() as f64, lists)
        };
        let (g_ms, g_lists) = time(BruteKernel::Gemm);
        let (s_ms, s_lists) = time(BruteKernel::Sparse);
        let (a_ms, _) = time(BruteKernel::Auto);
        let (equal, total) = counts_agreement(
            index,
            queries,
            prefilter,
            tau,
            BruteKernel::Sparse,
            BruteKernel::Gemm,
        );
        let nnz: f64 = queries
            .iter()
            .map(|&i| vop_score::sparse::mean_nonzeros(&index.patches_f32(i), index.dim()))
            .sum();
        // Entries of each image's pairs (the union of two neighbours' non-zeros), per patch.
        let (mut groups, mut buf) = (vop_score::sparse::SparseGroups::default(), Vec::new());
        let union: f64 = queries
            .iter()
            .map(|&i| {
                index.sparse_groups_into(i, &mut groups, &mut buf);
                groups.entries() as f64 / PATCHES as f64
            })
            .sum();
        let ids = |l: &[(usize, f32)]| l.iter().map(|x| x.0).collect::<Vec<_>>();
        let same_lists = g_lists
            .iter()
            .zip(&s_lists)
            .filter(|(a, b)| ids(a) == ids(b))
            .count();
        writeln!(
            md,
            "| {label} | {:.1} | {:.1} | {prefilter} | {g_ms:.1} | {s_ms:.1} | {:.2}× | {a_ms:.1} | {equal} of {total} | {same_lists} of {} |",
            nnz / queries.len() as f64,
            union / queries.len() as f64,
            g_ms / s_ms,
            queries.len()
        )?;
        Ok(())
    };
    for &(n, prefilter, share) in &[
        (500usize, 20usize, true),
        (5000, 100, false),
        (5000, 100, true),
    ] {
        let index = sparse_clustered_index(n, c.dim, 50, share, 5);
        let queries: Vec<usize> = (0..c.queries.min(n)).collect();
        let kind = if share {
            "neighbours share words"
        } else {
            "independent patches"
        };
        sparse_row(
            &mut md,
            format!("{n} synthetic, {kind}"),
            &index,
            prefilter,
            &queries,
            0.5,
        )?;
    }
    if let Some(path) = &c.real_index {
        let index = Index::open(path).with_context(|| format!("opening {}", path.display()))?;
        let tau = vop_score::retrieve::threshold(&index, &RetrieveConfig::default());
        let queries: Vec<usize> = (0..index.len()).collect();
        let n = index.len();
        sparse_row(
            &mut md,
            format!("{n} real ({}), τ = {tau:.3}", path.display()),
            &index,
            100.min(n - 1),
            &queries,
            tau,
        )?;
        // The sparse kernel alone, one thread: reading an image's pairs, and scoring one query
        // against them (query 0 against every other image, five passes, the fastest kept).
        let q = SparseSearchQuery::new(&index.patches_f32(0), index.dim());
        let (mut g, mut buf) = (SparseGroups::default(), Vec::new());
        let groups: Vec<SparseGroups> = (1..n)
            .map(|j| {
                index.sparse_groups_into(j, &mut g, &mut buf);
                g.clone()
            })
            .collect();
        let (mut load_us, mut kernel_us) = (f64::MAX, f64::MAX);
        for _ in 0..5 {
            let t = Instant::now();
            for j in 1..n {
                index.sparse_groups_into(j, &mut g, &mut buf);
                std::hint::black_box(&g);
            }
            load_us = load_us.min(ms(t) * 1e3 / (n - 1) as f64);
            let t = Instant::now();
            for g in &groups {
                std::hint::black_box(image_stats(&q, g, tau));
            }
            kernel_us = kernel_us.min(ms(t) * 1e3 / (n - 1) as f64);
        }
        let stored = (0..n).filter(|&i| index.has_sparse(i)).count();
        writeln!(
            md,
            "\nThe sparse kernel alone on the real index, one thread, per database image: reading its \
             pairs {load_us:.1} µs ({stored} of {n} images have them stored), scoring one query \
             against them {kernel_us:.1} µs."
        )?;
        // All-vs-all retrieval at 5 000 images of real embeddings: the real images repeated
        // (unique names), 200 evenly spread queries through `retrieve`, the queries in parallel
        // as `vop retrieve` runs them, prefilter 100 at the real index's τ.
        let reps = 5000usize.div_ceil(n);
        let embs: Vec<vop_score::Embedding> = (0..n * reps)
            .map(|i| vop_score::Embedding {
                patches: index.patches_f32(i % n),
                global: index.global(i % n).to_vec(),
            })
            .collect();
        let big = Index::from_embeddings(
            index.embedder().clone(),
            images(n * reps, "r", 640, 480),
            &embs,
        )?;
        drop(embs);
        let cfg = RetrieveConfig {
            prefilter: 100,
            top_k: 10,
            epsilon: Some(tau),
            ..Default::default()
        };
        let qs: Vec<usize> = (0..200).map(|i| i * big.len() / 200).collect();
        let t = Instant::now();
        std::hint::black_box(vop_score::retrieve::retrieve(
            &big,
            &cfg,
            Some(&qs),
            &|| {},
        )?);
        writeln!(
            md,
            "\nAll-vs-all retrieval over {} images of real embeddings (the {n} above, each {reps} times), \
             prefilter 100, τ = {tau:.3}, 200 queries in parallel: {:.2} ms per query.",
            big.len(),
            ms(t) / qs.len() as f64
        )?;
    }

    // 2. f16 storage conversion vs the dot products it feeds.
    let index = clustered_index(64, c.dim, 2);
    let mut buf = vec![0f32; PATCHES * c.dim];
    let t = Instant::now();
    for r in 0..200 {
        index.patches_into(r % 64, &mut buf);
    }
    let conv_us = ms(t) * 1e3 / 200.0;
    let q = index.patches_f32(0);
    let t = Instant::now();
    for r in 0..200 {
        let mut s = [vop_score::search::NeighbourStats::default(); PATCHES];
        index.patches_into(r % 64, &mut buf);
        vop_score::search::fold_block(&q, &buf, c.dim, 0.5, &mut s);
        std::hint::black_box(s);
    }
    let block_us = ms(t) * 1e3 / 200.0;
    writeln!(md, "\nf16 → f32 conversion of one image's patches: {conv_us:.0} µs; conversion + 256×256 similarity block: {block_us:.0} µs ({:.1} % of it is conversion).\n", 100.0 * conv_us / block_us)?;

    // 2b. The similarity kernels alone, one thread: 256 query patches × 4 images (1 024 rows).
    {
        use vop_features::kernels::{dots_i16, PackedI16, RowsI16};
        let mut db = vec![0f32; 4 * PATCHES * c.dim];
        for k in 0..4 {
            index.patches_into(k, &mut db[k * PATCHES * c.dim..(k + 1) * PATCHES * c.dim]);
        }
        let reps = 50usize;
        let qm = nalgebra::DMatrix::from_row_slice(PATCHES, c.dim, &q);
        let t = Instant::now();
        for _ in 0..reps {
            let dbm = nalgebra::DMatrixView::from_slice(&db, c.dim, 4 * PATCHES);
            std::hint::black_box(&qm * dbm);
        }
        let gemm_us = ms(t) * 1e3 / reps as f64;
        let mut packed = PackedI16::new();
        packed.pack(&q, c.dim);
        let mut rows = RowsI16::new();
        let t = Instant::now();
        for _ in 0..reps {
            rows.quantise(&db, c.dim);
            // Every tile is looked at (a visitor reading less lets the compiler drop work).
            dots_i16(&rows, &packed, |_, _, tile| {
                std::hint::black_box(tile);
            });
        }
        let i16_us = ms(t) * 1e3 / reps as f64;
        let macs = (PATCHES * 4 * PATCHES * c.dim) as f64;
        // The same block through the search backends (one chunk: one thread), with the f16
        // conversion and the fold into neighbour stats.
        let time_search = |kernel| {
            let brute = BruteForce::with_kernel(&index, kernel);
            let t = Instant::now();
            for _ in 0..reps {
                std::hint::black_box(brute.search(&q, &[1, 2, 3, 4], 0.5));
            }
            ms(t) * 1e3 / reps as f64
        };
        let (sg, si) = (
            time_search(BruteKernel::Gemm),
            time_search(BruteKernel::Int16),
        );
        writeln!(md, "Similarity kernels alone (one thread, 256 × 1 024 × {}): f32 GEMM {gemm_us:.0} µs ({:.1} G multiply-adds/s), i16 with quantisation {i16_us:.0} µs ({:.1} G/s): {:.2}×.\n", c.dim, macs / gemm_us / 1e3, macs / i16_us / 1e3, gemm_us / i16_us)?;
        writeln!(md, "The same block through the search backend (f16 conversion, kernel, fold into neighbour stats): f32 GEMM {sg:.0} µs, i16 {si:.0} µs: {:.2}×.\n", sg / si)?;
    }

    // 3. All-vs-all retrieval.
    writeln!(md, "### All-vs-all retrieval (brute force)\n")?;
    writeln!(
        md,
        "| images | prefilter | queries timed | s per query | all-vs-all s (measured or ×N) |"
    )?;
    writeln!(md, "|---|---|---|---|---|")?;
    for &n in &c.sizes {
        let index = clustered_index(n, c.dim, 3);
        let prefilter = if n >= 5000 { 100 } else { 20 };
        let cfg = RetrieveConfig {
            prefilter,
            epsilon: Some(0.5),
            search: SearchKind::Brute,
            ..Default::default()
        };
        let timed = n.min(200);
        let qs: Vec<usize> = (0..timed).collect();
        let t = Instant::now();
        vop_score::retrieve::retrieve(&index, &cfg, Some(&qs), &|| {})?;
        let s = t.elapsed().as_secs_f64();
        let per = s / timed as f64;
        let all = if timed == n {
            format!("{s:.1} (measured)")
        } else {
            format!("{:.0} (extrapolated)", per * n as f64)
        };
        writeln!(md, "| {n} | {prefilter} | {timed} | {per:.4} | {all} |")?;
    }

    if c.retrieval_only {
        return Ok(md);
    }

    // 4. RANSAC: 2000 tentative matches, 30 % inliers, from a calibrated two-camera scene.
    let spec = SceneSpec {
        n: 2000,
        outlier_frac: 0.7,
        noise_px: 0.3,
        ..Default::default()
    };
    let k = spec.k;
    let scene = two_view(&spec, 5);
    let (a, b) = (scene.a.clone(), scene.b.clone());
    let sorted = ratio_ordered(&scene, MODELLED_OUTLIER_OFFSET, 5);
    let (sa, sb) = (sorted.a, sorted.b);
    writeln!(md, "\n### Verification\n")?;
    writeln!(md, "RANSAC on 2000 matches with 30 % inliers, calibrated synthetic scene (`vop_graph::synthetic`, 0.3 px noise), 1.5 px Sampson threshold, cap 10 000, confidence 0.999, 5 seeds. *Order*: the order of the matches that PROSAC samples from — `none` = generation order (inliers evenly spread: no quality information, PROSAC's worst case), `modelled` = sorted by a modelled ratio-test value (`ratio_ordered`, outliers offset by {MODELLED_OUTLIER_OFFSET}; real pairs are measured below):\n")?;
    writeln!(md, "| estimator | sampling | order | ms per pair | iterations | residuals evaluated | inliers found | vs baseline |")?;
    writeln!(md, "|---|---|---|---|---|---|---|---|")?;
    let plain = RansacConfig {
        sprt: false,
        prosac: false,
        ..Default::default()
    };
    let sprt = RansacConfig {
        prosac: false,
        ..Default::default()
    };
    let prosac = RansacConfig::default();
    let mut base_ms = None;
    for (label, cfg, calibrated, modelled) in [
        ("F, 7-point, no SPRT (baseline)", plain, false, false),
        ("F, 7-point, SPRT", sprt, false, false),
        ("F, 7-point, SPRT", prosac, false, false),
        (
            "F, 7-point, SPRT (default without focal)",
            prosac,
            false,
            true,
        ),
        ("E, 5-point, SPRT", sprt, true, false),
        ("E, 5-point, SPRT (default with focal)", prosac, true, true),
    ] {
        let (pa, pb) = if modelled { (&sa, &sb) } else { (&a, &b) };
        let f_est = FundamentalEstimator { a: pa, b: pb };
        let e_est =
            EssentialEstimator::new(pa, pb, &k, &k).context("calibration not invertible")?;
        let runs: u64 = 5;
        let (mut iters, mut evals, mut found) = (0, 0, 0);
        let t = Instant::now();
        for s in 0..runs {
            let c = if calibrated {
                ransac(&e_est, &cfg, s)
            } else {
                ransac(&f_est, &cfg, s)
            };
            if let Some(c) = c {
                iters += c.iterations;
                evals += c.residuals_evaluated;
                found += c.inliers.len();
            }
        }
        let per = ms(t) / runs as f64;
        let base = *base_ms.get_or_insert(per);
        let n = runs as usize;
        let sampling = if cfg.prosac { "PROSAC" } else { "uniform" };
        let order = if !cfg.prosac {
            "–"
        } else if modelled {
            "modelled"
        } else {
            "none"
        };
        writeln!(
            md,
            "| {label} | {sampling} | {order} | {per:.2} | {} | {} | {} | {:.1}× faster |",
            iters / n,
            evals / n,
            found / n,
            base / per
        )?;
    }
    // Descriptor matching: 2 048 × 2 048 unit descriptors (a real pair's size), GEMM vs the
    // reference double loop, same matches. Half of b's descriptors are noisy copies of a's (true
    // matches), the rest independent.
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
    let mut desc = |n: usize| -> Vec<f32> {
        (0..n)
            .flat_map(|_| {
                let mut v: Vec<f32> = (0..128).map(|_| rng.random_range(0.0..1.0)).collect();
                l2_normalise(&mut v);
                v
            })
            .collect()
    };
    let da = desc(2048);
    let mut db = desc(2048);
    for (j, row) in db.chunks_exact_mut(128).take(1024).enumerate() {
        let src = &da[(2 * j) * 128..(2 * j + 1) * 128];
        for (x, y) in row.iter_mut().zip(src) {
            *x = y + 0.05 * (*x - 0.5);
        }
        l2_normalise(row);
    }
    let mcfg = vop_features::matching::MatchConfig::default();
    let t = Instant::now();
    let slow = vop_features::matching::match_descriptors_reference(&da, &db, &mcfg);
    let slow_ms = ms(t);
    let t = Instant::now();
    let reps = 5;
    let mut fast = Vec::new();
    for _ in 0..reps {
        fast = vop_features::matching::match_descriptors(&da, &db, &mcfg);
    }
    let fast_ms = ms(t) / f64::from(reps);
    writeln!(md, "\nMutual + ratio matching of 2 048 × 2 048 descriptors (one thread): reference double loop {slow_ms:.0} ms, GEMM {fast_ms:.1} ms ({:.1}× faster), {} vs {} matches.\n", slow_ms / fast_ms, slow.len(), fast.len())?;
    let t = Instant::now();
    let mut acc = 0.0;
    let f_any = nalgebra::Matrix3::new(0.0, -1.0, 0.3, 1.0, 0.0, -0.2, -0.3, 0.2, 0.0);
    for _ in 0..1000 {
        for (x, y) in a.iter().zip(&b) {
            acc += sampson_sq(&f_any, *x, *y);
        }
    }
    std::hint::black_box(acc);
    let score_us = ms(t) / 1000.0 * 1e3;
    writeln!(md, "\nScoring all 2000 matches once: {score_us:.0} µs. At 30 % inliers a 7-point sample is all-inlier with probability 0.3⁷ ≈ 2.2·10⁻⁴ (8-point: 6.6·10⁻⁵), so uniform sampling hits the 10 000 cap whatever the per-hypothesis cost; the 5-point sample (0.3⁵ ≈ 2.4·10⁻³) needs ~2 800 draws for 99.9 %.\n")?;

    if let Some(dir) = &c.images {
        let found =
            vop_io::image_io::discover_images(dir, vop_io::image_io::DiscoverOptions::default())?;
        let imgs: Vec<_> = found
            .images
            .iter()
            .take(8)
            .map(|e| {
                vop_io::image_io::load_image(&e.path, vop_io::image_io::DEFAULT_MAX_ALLOC_BYTES)
            })
            .collect::<Result<_, _>>()?;
        let t = Instant::now();
        let inputs: Vec<_> = imgs
            .iter()
            .map(|i| vop_score::preprocess::preprocess(&i.rgb, Layout::Paper))
            .collect();
        let pre_ms = ms(t) / imgs.len() as f64;
        let t = Instant::now();
        for inp in &inputs {
            std::hint::black_box(
                vop_score::builtin::BuiltinEmbedder.embed_batch(std::slice::from_ref(inp))?,
            );
        }
        let emb_ms = ms(t) / imgs.len() as f64;
        // Features of every image with one setting: (features, total keypoints, ms per image).
        let extract_all = |cfg: &vop_features::FeatureConfig| {
            let t = Instant::now();
            let f: Vec<_> = imgs
                .iter()
                .map(|i| vop_features::extract(&i.rgb, cfg))
                .collect();
            let kp: usize = f.iter().map(|x| x.keypoints.len()).sum();
            (f, kp, ms(t) / imgs.len() as f64)
        };
        // The embedder's settings, then the verifier's own default (upsampled pyramid).
        let (feats, nkp, feat_ms) = extract_all(&vop_score::bow::BowEmbedder::feature_config());
        let (vfeats, vnkp, vfeat_ms) =
            extract_all(&vop_graph::verify::VerifyConfig::default().features);
        // The default embedder on top of those features: vocabulary once, then per image.
        let t = Instant::now();
        let vocab = vop_score::bow::Vocabulary::learn(&feats, vop_score::bow::DEFAULT_WORDS, 0);
        let vocab_ms = ms(t);
        let words = vocab.len();
        let bow = vop_score::bow::BowEmbedder::new(vocab)?;
        let t = Instant::now();
        for f in &feats {
            std::hint::black_box(bow.embed_features(f));
        }
        let bow_ms = ms(t) / imgs.len() as f64;
        writeln!(md, "Real photos ({}, first {} images, {}×{} px): preprocessing {pre_ms:.1} ms, built-in embedding {emb_ms:.2} ms per image ({:.0} images/s on {threads} threads excluding decode); feature extraction for the embedder (not upsampled) {feat_ms:.0} ms per image, {} keypoints on average; for the verifier (default: upsampled) {vfeat_ms:.0} ms per image, {} keypoints on average (pycolmap SIFT: ≈ 1200 ms per 1024-px image on this machine, from ../shared/docs/dependencies.md).\n",
            dir.display(), imgs.len(), imgs[0].rgb.width(), imgs[0].rgb.height(), 1e3 / (pre_ms + emb_ms), nkp / imgs.len(), vnkp / imgs.len())?;
        writeln!(md, "Bag-of-words embedding (the default) of those features: vocabulary of {words} words from these {} images {vocab_ms:.0} ms, then {bow_ms:.1} ms per image ({:.0} images/s on one thread); a standalone `vop index` adds the embedder's feature extraction above; `vop pairs` hands those features on to verification only with `--no-upsample` (equal settings).\n", imgs.len(), 1e3 / bow_ms)?;
        real_pair_ransac(&mut md, &vfeats)?;
    }

    #[cfg(feature = "onnx")]
    if let Some(m) = &c.model {
        let e = vop_score::onnx::OnnxEmbedder::load(m, None, 8)?;
        let input = vop_score::preprocess::preprocess(
            &image::RgbImage::from_pixel(640, 480, image::Rgb([90, 120, 200])),
            e.id().layout,
        );
        let batch: Vec<_> = (0..8).map(|_| input.clone()).collect();
        e.embed_batch(&batch)?;
        let t = Instant::now();
        let rounds = 4;
        for _ in 0..rounds {
            std::hint::black_box(e.embed_batch(&batch)?);
        }
        let per = ms(t) / (rounds * batch.len()) as f64;
        writeln!(
            md,
            "### ONNX\n\n{}: {per:.1} ms per image (batch 8, {threads} threads), D = {}, G = {}.\n",
            m.display(),
            e.id().dim,
            e.id().global_dim
        )?;
    }

    // 5. Builder on 20 000 images with a replay verifier.
    let n = 20_000;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let mut pairs = Vec::new();
    let mut counts = HashMap::new();
    for q in 0..n {
        for r in 1..=10 {
            let d = (q + rng.random_range(1..50)) % n;
            if d == q {
                continue;
            }
            pairs.push(Candidate {
                query: q,
                db: d,
                score: 1.0 / r as f32,
                rank: r,
            });
            counts.insert(
                (q.min(d), q.max(d)),
                if rng.random_range(0..10) < 7 { 50 } else { 3 },
            );
        }
    }
    let cands = CandidateList {
        names: (0..n).map(|i| format!("i{i}")).collect(),
        pairs,
        settings: serde_json::Value::Null,
    };
    let verifier = ReplayVerifier::from_counts(counts);
    let t = Instant::now();
    let res = build(
        &cands,
        &verifier,
        &BuilderConfig {
            extra: 1,
            ..BuilderConfig::paper(0)
        },
    );
    let bs = t.elapsed().as_secs_f64();
    writeln!(md, "Pose-graph builder, 20 000 images × 10 synthetic candidates, replayed inlier counts: {bs:.2} s ({} edges processed, {} verifications replayed, {} components).\n", res.stats.processed, res.stats.ransac_runs + res.stats.densify_ransacs, res.stats.components)?;

    Ok(md)
}

fn positions(n: usize, seed: u64) -> Vec<Option<[f64; 3]>> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let side = (n as f64).sqrt().ceil() as usize;
    (0..n)
        .map(|i| {
            // 20 m grid (a survey at 80 % overlap), ±3 m GPS noise, 100 ± 2 m altitude.
            let (x, y) = ((i % side) as f64 * 20.0, (i / side) as f64 * 20.0);
            Some([
                x + rng.random_range(-3.0..3.0),
                y + rng.random_range(-3.0..3.0),
                100.0 + rng.random_range(-2.0..2.0),
            ])
        })
        .collect()
}

/// kiddo against brute force on synthetic survey positions.
fn spatial() -> Result<String> {
    let mut md = String::new();
    writeln!(md, "| positions | kiddo: build + all queries | kiddo per query | brute force per query | ratio | checked |")?;
    writeln!(md, "|---|---|---|---|---|---|")?;
    for n in [1_000usize, 20_000, 200_000] {
        let pts = positions(n, 1);
        let t = Instant::now();
        let fast = spatial_neighbours(&pts, 6, 80.0);
        let kd = t.elapsed().as_secs_f64();
        let (brute, checked) = if n <= 20_000 {
            let t = Instant::now();
            let slow = spatial_neighbours_brute(&pts, 6, 80.0);
            let per = t.elapsed().as_secs_f64() / n as f64;
            let same = slow
                .iter()
                .zip(&fast)
                .filter(|(a, b)| a.iter().map(|e| e.0).eq(b.iter().map(|e| e.0)))
                .count();
            (per, format!("{same} of {n} neighbour lists equal"))
        } else {
            // Quadratic: a sample of 2 000 queries.
            let sample = 2_000;
            let t = Instant::now();
            for q in 0..sample {
                let p = pts[q].unwrap_or_default();
                let mut d: Vec<(f64, usize)> = pts
                    .iter()
                    .enumerate()
                    .filter(|&(j, _)| j != q)
                    .filter_map(|(j, o)| {
                        o.map(|o| {
                            let d2 = (p[0] - o[0]).powi(2)
                                + (p[1] - o[1]).powi(2)
                                + (p[2] - o[2]).powi(2);
                            (d2, j)
                        })
                    })
                    .collect();
                d.select_nth_unstable_by(6, |a, b| a.0.total_cmp(&b.0));
                std::hint::black_box(&d[..6]);
            }
            (
                t.elapsed().as_secs_f64() / sample as f64,
                format!("timed on {sample} queries"),
            )
        };
        let per_q = kd / n as f64;
        writeln!(
            md,
            "| {n} | {:.1} ms | {:.2} µs | {:.1} µs | {:.0}× | {checked} |",
            kd * 1e3,
            per_q * 1e6,
            brute * 1e6,
            brute / per_q
        )?;
    }
    Ok(md)
}
