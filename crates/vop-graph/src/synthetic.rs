//! Seeded synthetic two-view scenes: the ground truth that the geometry tests and the
//! verification benchmark (`crates/vop-bench`) share, so both measure the same thing. Compiled
//! for this crate's tests and with the `synthetic` feature.

use nalgebra::{Matrix3, Rotation3, Vector3};
use rand::{Rng, SeedableRng};

/// How to make a scene.
#[derive(Debug, Clone, Copy)]
pub struct SceneSpec {
    /// Matches to make.
    pub n: usize,
    /// Share of matches whose second point is uniform noise in the image.
    pub outlier_frac: f64,
    /// Gaussian noise on every point, pixels.
    pub noise_px: f64,
    /// Depth range of the points in camera a; equal ends = a plane (a degenerate scene).
    pub depth: (f64, f64),
    /// Half-extent of the points in x and y, scene units.
    pub extent: (f64, f64),
    /// Calibration of both cameras (identity: normalised coordinates).
    pub k: Matrix3<f64>,
    /// Rotation from camera a to camera b.
    pub rotation: Matrix3<f64>,
    /// Translation from camera a to camera b.
    pub translation: Vector3<f64>,
    /// Image size for the outliers, pixels.
    pub size: (f64, f64),
}

impl Default for SceneSpec {
    /// 640 × 480 cameras with f = 800, an 11° turn and a mostly sideways baseline, points 4–10
    /// units deep: a typical wide-baseline pair.
    fn default() -> Self {
        SceneSpec {
            n: 500,
            outlier_frac: 0.0,
            noise_px: 0.0,
            depth: (4.0, 10.0),
            extent: (3.0, 2.0),
            k: Matrix3::new(800.0, 0.0, 320.0, 0.0, 800.0, 240.0, 0.0, 0.0, 1.0),
            rotation: *Rotation3::from_euler_angles(0.05, -0.2, 0.03).matrix(),
            translation: Vector3::new(-1.0, 0.1, 0.2),
            size: (640.0, 480.0),
        }
    }
}

/// A generated scene: matched points in a and b, which matches are true, and the 3-D points.
#[derive(Debug, Clone)]
pub struct Scene {
    /// Points in image a.
    pub a: Vec<[f64; 2]>,
    /// Matched points in image b.
    pub b: Vec<[f64; 2]>,
    /// True for a match of the same 3-D point.
    pub inlier: Vec<bool>,
    /// The 3-D points in camera a's frame.
    pub points: Vec<Vector3<f64>>,
}

fn gauss(rng: &mut rand_chacha::ChaCha8Rng) -> f64 {
    let (u, v): (f64, f64) = (rng.random_range(1e-9..1.0), rng.random_range(0.0..1.0));
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

/// Random 3-D points seen by two cameras, with noise and outliers as `spec` says.
pub fn two_view(spec: &SceneSpec, seed: u64) -> Scene {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let s = spec;
    let mut out = Scene {
        a: Vec::with_capacity(s.n),
        b: Vec::with_capacity(s.n),
        inlier: Vec::with_capacity(s.n),
        points: Vec::with_capacity(s.n),
    };
    while out.a.len() < s.n {
        let z = if s.depth.0 >= s.depth.1 {
            s.depth.0
        } else {
            rng.random_range(s.depth.0..s.depth.1)
        };
        let p = Vector3::new(
            rng.random_range(-s.extent.0..s.extent.0),
            rng.random_range(-s.extent.1..s.extent.1),
            z,
        );
        let (pa, pb) = (s.k * p, s.k * (s.rotation * p + s.translation));
        if pb[2] <= 1e-9 {
            continue;
        }
        let inlier = rng.random_range(0.0..1.0) >= s.outlier_frac;
        let xa = [
            pa[0] / pa[2] + s.noise_px * gauss(&mut rng),
            pa[1] / pa[2] + s.noise_px * gauss(&mut rng),
        ];
        let xb = if inlier {
            [
                pb[0] / pb[2] + s.noise_px * gauss(&mut rng),
                pb[1] / pb[2] + s.noise_px * gauss(&mut rng),
            ]
        } else {
            [
                rng.random_range(0.0..s.size.0),
                rng.random_range(0.0..s.size.1),
            ]
        };
        out.a.push(xa);
        out.b.push(xb);
        out.inlier.push(inlier);
        out.points.push(p);
    }
    out
}

/// The scene's matches sorted best first by a modelled ratio-test value: uniform in [0, 1) for
/// true matches and in [offset, 1 + offset) for false ones, so that with `offset` > 0 the best
/// matches hold more than the overall share of inliers (as the ratio test orders real pairs) and
/// with 0 the order carries no information (PROSAC's worst case).
pub fn ratio_ordered(scene: &Scene, outlier_offset: f64, seed: u64) -> Scene {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut keyed: Vec<(f64, usize)> = (0..scene.a.len())
        .map(|i| {
            let q: f64 = rng.random_range(0.0..1.0);
            (
                if scene.inlier[i] {
                    q
                } else {
                    q + outlier_offset
                },
                i,
            )
        })
        .collect();
    keyed.sort_by(|x, y| x.0.total_cmp(&y.0));
    let pick = |i: usize| keyed[i].1;
    Scene {
        a: (0..keyed.len()).map(|i| scene.a[pick(i)]).collect(),
        b: (0..keyed.len()).map(|i| scene.b[pick(i)]).collect(),
        inlier: (0..keyed.len()).map(|i| scene.inlier[pick(i)]).collect(),
        points: (0..keyed.len()).map(|i| scene.points[pick(i)]).collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scenes_are_seeded_and_true_matches_satisfy_the_epipolar_constraint() {
        let spec = SceneSpec {
            n: 200,
            outlier_frac: 0.3,
            ..Default::default()
        };
        let (s, again) = (two_view(&spec, 5), two_view(&spec, 5));
        assert_eq!(s.a, again.a);
        assert_ne!(s.a, two_view(&spec, 6).a);
        let t = spec.translation;
        let tx = Matrix3::new(0.0, -t[2], t[1], t[2], 0.0, -t[0], -t[1], t[0], 0.0);
        let kinv = spec.k.try_inverse().unwrap();
        let f = kinv.transpose() * tx * spec.rotation * kinv;
        let outliers = s.inlier.iter().filter(|&&x| !x).count();
        assert!((40..=80).contains(&outliers), "{outliers}");
        for i in 0..s.a.len() {
            let (xa, xb) = (
                Vector3::new(s.a[i][0], s.a[i][1], 1.0),
                Vector3::new(s.b[i][0], s.b[i][1], 1.0),
            );
            if s.inlier[i] {
                assert!((xb.transpose() * f * xa)[0].abs() < 1e-9);
            }
        }
        let sorted = ratio_ordered(&s, 0.5, 1);
        let top = sorted.inlier[..50].iter().filter(|&&x| x).count();
        assert!(top > 45, "best tenth holds the inliers: {top}");
    }
}
