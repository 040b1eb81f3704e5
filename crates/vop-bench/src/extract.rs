//! `vop-bench extract`: vop's per-photo feature work on real photos, on one core, stage by stage
//! and against the two-pass baseline of the same run: the embedder's own-resolution features and
//! the verifier's upsampled ones extracted separately (two pyramids per photo) against one pass
//! that gives both ([`vop_features::extract_many`]), then the bag-of-words words (one GEMM per
//! photo) and the embedding. Decoding is timed apart and left out of the others.

use anyhow::{Context, Result};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;
use vop_features::{extract, extract_many, FeatureConfig, Features};

/// Arguments of `vop-bench extract`.
#[derive(Debug, clap::Args)]
pub struct ExtractArgs {
    #[command(flatten)]
    pub out: crate::OutArgs,
    /// Image folders (every photo of each is timed).
    #[arg(long, value_delimiter = ',', required = true)]
    pub images: Vec<PathBuf>,
    /// Runs of every stage; the table gives the fastest and the median run.
    #[arg(long, default_value_t = 3)]
    pub repeats: usize,
}

/// Fastest and median of `repeats` runs of `f`, in ms per photo.
fn timed(repeats: usize, photos: usize, mut f: impl FnMut()) -> (f64, f64) {
    let mut t: Vec<f64> = (0..repeats.max(1))
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3 / photos as f64
        })
        .collect();
    t.sort_by(f64::total_cmp);
    (t[0], t[t.len() / 2])
}

/// Runs the benchmark and returns its markdown.
pub fn run(c: &ExtractArgs) -> Result<String> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    pool.install(|| run_on_one_core(c))
}

fn run_on_one_core(c: &ExtractArgs) -> Result<String> {
    let mut entries = Vec::new();
    for dir in &c.images {
        let found =
            vop_io::image_io::discover_images(dir, vop_io::image_io::DiscoverOptions::default())
                .with_context(|| format!("reading {}", dir.display()))?;
        entries.extend(found.images);
    }
    anyhow::ensure!(!entries.is_empty(), "no photos in {:?}", c.images);
    let n = entries.len();
    let mut md = String::new();
    let t = Instant::now();
    let imgs: Vec<_> = entries
        .iter()
        .map(|e| vop_io::image_io::load_image(&e.path, vop_io::image_io::DEFAULT_MAX_ALLOC_BYTES))
        .collect::<Result<_, _>>()?;
    let decode_ms = t.elapsed().as_secs_f64() * 1e3 / n as f64;
    let (w, h) = (imgs[0].rgb.width(), imgs[0].rgb.height());
    let own = vop_score::bow::BowEmbedder::feature_config();
    let up = vop_graph::verify::VerifyConfig::default().features;
    let extract_all = |cfg: &FeatureConfig| -> Vec<Features> {
        imgs.iter().map(|i| extract(&i.rgb, cfg)).collect()
    };
    let r = c.repeats;
    let own_t = timed(r, n, || {
        std::hint::black_box(extract_all(&own));
    });
    let up_t = timed(r, n, || {
        std::hint::black_box(extract_all(&up));
    });
    let mut both = Vec::new();
    let one_t = timed(r, n, || {
        both = imgs
            .iter()
            .map(|i| extract_many(&i.rgb, &[own, up]))
            .collect();
    });
    let own_feats: Vec<Features> = both.iter().map(|b| b[0].clone()).collect();
    let same = own_feats
        .iter()
        .zip(extract_all(&own))
        .all(|(a, b)| a.keypoints == b.keypoints && a.descriptors == b.descriptors);
    let (kp_own, kp_up) = both.iter().fold((0, 0), |(a, b), f| {
        (a + f[0].keypoints.len(), b + f[1].keypoints.len())
    });
    // The verifier's keypoints of octaves ≥ 0 are the own-resolution ones it shares (same
    // position, scale and orientation); the rest are octave −1's small scales.
    let shared: usize = both
        .iter()
        .map(|f| {
            f[1].keypoints
                .iter()
                .filter(|k| f[0].keypoints.contains(k))
                .count()
        })
        .sum();
    let vocab = vop_score::bow::Vocabulary::learn(&own_feats, vop_score::bow::DEFAULT_WORDS, 0);
    let k = vocab.len();
    let words_t = timed(r, n, || {
        for f in &own_feats {
            std::hint::black_box(vop_score::bow::assign(&vocab.words, &f.descriptors));
        }
    });
    let t = Instant::now();
    let vocab2 = vop_score::bow::Vocabulary::learn(&own_feats, vop_score::bow::DEFAULT_WORDS, 0);
    let learn_ms = t.elapsed().as_secs_f64() * 1e3;
    anyhow::ensure!(vocab2 == vocab, "the vocabulary is not deterministic");
    let bow = vop_score::bow::BowEmbedder::new(vocab)?;
    let embed_t = timed(r, n, || {
        for f in &own_feats {
            std::hint::black_box(bow.embed_features(f));
        }
    });
    // GEMM operations of the words: 2·n·k·128 per photo.
    let avg_desc = kp_own as f64 / n as f64;
    let gflop = 2.0 * avg_desc * k as f64 * 128.0 / 1e9;
    writeln!(md, "{n} photos ({w}×{h} px first; folders {:?}), one core, fastest / median of {r} runs, ms per photo:\n", c.images)?;
    writeln!(md, "| stage | fastest | median |")?;
    writeln!(md, "|---|---|---|")?;
    writeln!(
        md,
        "| decode (once, not in the rows below) | {decode_ms:.1} | — |"
    )?;
    writeln!(
        md,
        "| embedder's features alone (own resolution, {} keypoints) | {:.1} | {:.1} |",
        kp_own / n,
        own_t.0,
        own_t.1
    )?;
    writeln!(
        md,
        "| verifier's features alone (upsampled, {} keypoints) | {:.1} | {:.1} |",
        kp_up / n,
        up_t.0,
        up_t.1
    )?;
    writeln!(
        md,
        "| **two passes** (the two rows above, today's baseline) | {:.1} | {:.1} |",
        own_t.0 + up_t.0,
        own_t.1 + up_t.1
    )?;
    writeln!(
        md,
        "| **one pass** for both (`extract_many`) | {:.1} | {:.1} |",
        one_t.0, one_t.1
    )?;
    writeln!(
        md,
        "| words: {avg_desc:.0} descriptors against {k} words ({gflop:.2} GFLOP) | {:.2} | {:.2} |",
        words_t.0, words_t.1
    )?;
    writeln!(
        md,
        "| bag-of-words embedding (words included) | {:.2} | {:.2} |",
        embed_t.0, embed_t.1
    )?;
    writeln!(md, "\nOne pass / two passes: {:.2} (fastest runs). Own-resolution features of the one pass equal those extracted alone: {same}. Of the verifier's {} keypoints per photo, {:.0} % come from octave −1 (the 2× upsampled octave) and {:.0} % are own-resolution keypoints; the own-resolution set keeps {} per photo. Vocabulary of {k} words learned from these photos' features: {learn_ms:.0} ms (once per collection).",
        one_t.0 / (own_t.0 + up_t.0), kp_up / n, 100.0 * (kp_up - shared) as f64 / kp_up.max(1) as f64, 100.0 * shared as f64 / kp_up.max(1) as f64, kp_own / n)?;
    Ok(md)
}
