//! Every fuzz target on the stable toolchain, as CI runs them: seeds that vop's own writers make
//! (so they follow the current formats), then [`MUTANTS`] seeded mutations of each (bit flips,
//! interesting bytes, truncations, cuts, repeats, splices). Each input runs in-process under an
//! allocator that records the peak; a panic names the target and the input, saved for replay.
//! Coverage-guided fuzzing of the same functions: `fuzz/` (cargo-fuzz, nightly).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::io::Write;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Generated inputs per target.
const MUTANTS: usize = 1200;
/// Peak memory any one target may reach over all its inputs (the readers check a declared size
/// against the bytes before allocating it, so a small input never allocates much).
const PEAK_BOUND: usize = 256 << 20;

struct Counting;
static NOW: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY-free wrapper: every call forwards to the system allocator and only counts.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            let now = NOW.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
            PEAK.fetch_max(now, Ordering::Relaxed);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        NOW.fetch_sub(layout.size(), Ordering::Relaxed);
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;

/// xorshift64*: the mutations' one source of randomness, seeded per target.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const INTERESTING: [u8; 8] = [0, 1, 0x7f, 0x80, 0xff, b'0', b'-', b'"'];

/// Runs target `name` on `seeds`, all of which it must accept, and their mutants.
fn run(name: &str, seeds: &[Vec<u8>]) {
    run_with(name, seeds, seeds.len());
}

fn mutate(seeds: &[Vec<u8>], rng: &mut Rng) -> Vec<u8> {
    let mut d = seeds[rng.below(seeds.len())].clone();
    for _ in 0..=rng.below(4) {
        let n = d.len();
        match rng.below(7) {
            0 if n > 0 => {
                let i = rng.below(n);
                d[i] ^= 1 << rng.below(8);
            }
            1 if n > 0 => {
                let i = rng.below(n);
                d[i] = INTERESTING[rng.below(INTERESTING.len())];
            }
            2 => d.truncate(rng.below(n + 1)),
            3 if n > 0 => {
                let (a, b) = (rng.below(n), rng.below(n));
                d.drain(a.min(b)..a.max(b));
            }
            4 if n > 0 => {
                let (a, len) = (rng.below(n), 1 + rng.below(64));
                let chunk = d[a..(a + len).min(n)].to_vec();
                let at = rng.below(n + 1);
                d.splice(at..at, chunk);
            }
            5 => {
                let other = &seeds[rng.below(seeds.len())];
                let cut = rng.below(d.len() + 1);
                d.truncate(cut);
                d.extend_from_slice(&other[rng.below(other.len() + 1)..]);
            }
            _ => {
                let at = rng.below(n + 1);
                let bytes: Vec<u8> = (0..=rng.below(16)).map(|_| rng.next() as u8).collect();
                d.splice(at..at, bytes);
            }
        }
    }
    d
}

/// Runs target `name` on `seeds` (the first `valid` of which it must accept) and their mutants.
fn run_with(name: &str, seeds: &[Vec<u8>], valid: usize) {
    let target = vop_fuzz::TARGETS
        .iter()
        .find(|(n, _)| *n == name)
        .map(|t| t.1)
        .expect("a target of that name");
    assert!(!seeds.is_empty());
    let mut rng =
        Rng(u64::from(blake3::hash(name.as_bytes()).as_bytes()[0]) | 0x9E37_79B9_0000_0001);
    let base = NOW.load(Ordering::Relaxed);
    PEAK.store(base, Ordering::Relaxed);
    let inputs = seeds
        .iter()
        .cloned()
        .chain((0..MUTANTS).map(|_| mutate(seeds, &mut rng)));
    let mut accepted = 0;
    for (k, input) in inputs.enumerate() {
        let Ok(ok) = std::panic::catch_unwind(|| target(&input)) else {
            let dir = std::env::temp_dir().join("vop-fuzz-crashes");
            std::fs::create_dir_all(&dir).unwrap();
            let p = dir.join(format!("{name}-{k}"));
            std::fs::write(&p, &input).unwrap();
            panic!("{name}: input {k} panicked; saved to {}", p.display());
        };
        // The seeds are what vop writes: a reader that refused them would be tested on nothing
        // but its first check.
        assert!(ok || k >= valid, "{name}: seed {k} refused");
        accepted += usize::from(ok && k >= seeds.len());
    }
    let peak = PEAK.load(Ordering::Relaxed).saturating_sub(base);
    assert!(peak < PEAK_BOUND, "{name}: peak {peak} bytes");
    eprintln!(
        "{name}: {} inputs ({accepted} of {MUTANTS} mutants accepted), peak {} kB",
        seeds.len() + MUTANTS,
        peak >> 10
    );
}

fn index_seed() -> Vec<u8> {
    use vop_score::index::IndexedImage;
    let embs: Vec<vop_score::Embedding> = (0..3)
        .map(|i| vop_score::Embedding {
            patches: (0..vop_score::PATCHES * 4)
                .map(|k| if (k + i) % 3 == 0 { 0.5 } else { 0.0 })
                .collect(),
            global: vec![i as f32, 1.0],
        })
        .collect();
    let images = vop_fuzz::NAMES
        .iter()
        .map(|n| IndexedImage {
            name: (*n).into(),
            width: 64,
            height: 48,
            focal_px: Some(50.0),
            content: Some("00ff".into()),
        })
        .collect();
    let index = vop_score::synthetic::index_of(
        vop_score::synthetic::embedder_id("toy", 4, 2),
        images,
        &embs,
    );
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("i.vopi");
    index.write(&p).unwrap();
    std::fs::read(p).unwrap()
}

fn index_reader() {
    run_with("index_reader", &[index_seed(), Vec::new()], 1);
}

fn pairs_reader() {
    use vop_score::candidates::{Candidate, CandidateList};
    let list = CandidateList {
        names: vop_fuzz::NAMES.map(String::from).to_vec(),
        pairs: vec![
            Candidate {
                query: 0,
                db: 1,
                score: 3.5,
                rank: 1,
            },
            Candidate {
                query: 2,
                db: 0,
                score: 1.25,
                rank: 1,
            },
        ],
        settings: None,
    };
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("c.txt");
    list.write(&p).unwrap();
    run(
        "pairs_reader",
        &[
            std::fs::read(p).unwrap(),
            b"a.jpg b.jpg\nb.jpg c.jpg\n".to_vec(),
            b"# comment\na.jpg c.jpg 12\n".to_vec(),
        ],
    );
}

fn colmap_blobs() {
    let mut seed = Vec::new();
    for v in [2i64, 6, 2, 128, 3, 9] {
        seed.extend_from_slice(&v.to_le_bytes());
    }
    // 41 × 304 / 256 = 48: the keypoint blob is the first 48 bytes.
    seed.push(41);
    seed.extend((0..2 * 6 * 4 + 2 * 128).map(|k| k as u8));
    run("colmap_blobs", &[seed]);
}

fn npz(members: &[(&str, Vec<u8>)], method: zip::CompressionMethod) -> Vec<u8> {
    let mut z = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default().compression_method(method);
    for (name, bytes) in members {
        z.start_file(*name, opts).unwrap();
        z.write_all(bytes).unwrap();
    }
    z.finish().unwrap().into_inner()
}

fn npz_import() {
    let (n, d, g) = (2usize, 2usize, 3usize);
    let mut names = Vec::new();
    for s in ["a.jpg", "b.jpg"] {
        for c in s.chars() {
            names.extend_from_slice(&u32::from(c).to_le_bytes());
        }
    }
    let f32s = |len: usize| -> Vec<u8> {
        (0..len)
            .flat_map(|k| ((k % 7) as f32 * 0.25).to_le_bytes())
            .collect()
    };
    let members = [
        (
            "names.npy",
            vop_score::synthetic::npy("<U5", "(2,)", &names),
        ),
        (
            "patches.npy",
            vop_score::synthetic::npy("<f4", &format!("({n}, 256, {d})"), &f32s(n * 256 * d)),
        ),
        (
            "global.npy",
            vop_score::synthetic::npy("<f4", &format!("({n}, {g})"), &f32s(n * g)),
        ),
    ];
    run(
        "npz_import",
        &[
            npz(&members, zip::CompressionMethod::Stored),
            npz(&members, zip::CompressionMethod::Deflated),
        ],
    );
}

fn verified_parts() {
    use vop_graph::verified_file::Recorded;
    let names = vop_fuzz::NAMES.map(String::from).to_vec();
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("v.jsonl");
    let ok = vop_graph::Verification {
        inliers: 42,
        ..Default::default()
    };
    vop_graph::verified_file::write(
        &p,
        &names,
        &vop_graph::verify::VerifierRecord::default(),
        &[
            (
                (0, 1),
                Recorded {
                    seed: 7,
                    result: Ok(ok),
                },
            ),
            (
                (1, 2),
                Recorded {
                    seed: 8,
                    result: Ok(vop_graph::Verification::default()),
                },
            ),
        ],
    )
    .unwrap();
    run("verified_parts", &[std::fs::read(p).unwrap()]);
}

fn positions_json() {
    use vop_score::gps::{GeoPosition, PositionSource, Positions};
    let names = vop_fuzz::NAMES.map(String::from).to_vec();
    let geo = GeoPosition {
        lat_deg: 50.8,
        lon_deg: -0.13,
        alt_m: 41.0,
    };
    let pos = Positions {
        local: vec![Some([1.5, -2.0, 0.25]), None, Some([0.0, 3.0, 1.0])],
        geo: vec![Some(geo), None, None],
        source: vec![
            Some(PositionSource::Exif),
            None,
            Some(PositionSource::PosePrior),
        ],
    };
    let d = tempfile::tempdir().unwrap();
    let p = d.path().join("p.json");
    vop_score::gps::write_positions(&p, &names, &pos).unwrap();
    run("positions_json", &[std::fs::read(p).unwrap()]);
}

fn pose_prior_csv() {
    run(
        "pose_prior_csv",
        &[
            b"name,x,y,z\na.jpg,1.0,2.0,3.0\nb.jpg,-1e3,0,7.25,12,4\n# note\n".to_vec(),
            b"c.jpg,0.5,0.5,0.5\n".to_vec(),
        ],
    );
}

fn feature_cache() {
    use vop_features::{FeatureConfig, Features, Keypoint};
    let f = Features {
        keypoints: (0..3)
            .map(|i| Keypoint {
                x: i as f32,
                y: 2.0,
                scale: 1.5,
                orientation: 0.5,
                response: 0.01,
            })
            .collect(),
        descriptors: (0..3 * 128).map(|k| (k % 5) as f32 * 0.1).collect(),
        width: 64,
        height: 48,
    };
    let d = tempfile::tempdir().unwrap();
    let cache =
        vop_features::cache::FeatureCache::new(d.path(), &FeatureConfig::default()).unwrap();
    cache.store(b"photo", &f, Some(55.0)).unwrap();
    let with_focal = std::fs::read(cache.path_for(b"photo")).unwrap();
    cache.store(b"other", &f, None).unwrap();
    let without = std::fs::read(cache.path_for(b"other")).unwrap();
    run("feature_cache", &[with_focal, without]);
}

fn exif_gps() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fixtures/drone_gps");
    let mut seeds: Vec<Vec<u8>> = std::fs::read_dir(&dir)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("jpg")))
        .take(2)
        // The EXIF block sits at the start: 64 kB keeps the inputs small.
        .map(|p| {
            std::fs::read(p)
                .unwrap()
                .into_iter()
                .take(64 << 10)
                .collect()
        })
        .collect();
    assert!(!seeds.is_empty(), "no GPS photo in {}", dir.display());
    assert!(
        seeds.iter().any(|s| vop_score::gps::exif_gps(s).is_some()),
        "the seeds carry GPS"
    );
    let valid = seeds.len();
    seeds.push(Vec::new());
    run_with("exif_gps", &seeds, valid);
}

/// One test, the targets one after another: the allocator's peak is then one target's alone.
#[test]
fn every_reader_survives_its_mutants_with_bounded_memory() {
    index_reader();
    pairs_reader();
    colmap_blobs();
    npz_import();
    verified_parts();
    positions_json();
    pose_prior_csv();
    feature_cache();
    exif_gps();
    assert_eq!(vop_fuzz::TARGETS.len(), 9, "a target without seeds here");
}
