//! Relative pose and baseline of a verified pair: the essential matrix decomposed into R, t
//! (cheirality picks one of four), the inliers triangulated, and their triangulation angles.
//!
//! Overlap is not enough for an incremental mapper: COLMAP starts a model only from a pair with
//! ≥ 100 inliers, a median triangulation angle ≥ 16° and a baseline that is not along the second
//! camera's optical axis (|t_z| < 0.95 of the unit translation), and what it registers later is
//! as accurate as the spread of viewing directions allows. The builder reads these numbers to
//! pick pairs that reconstruct, not only pairs that overlap. Conventions as COLMAP's
//! `cam2_from_cam1`: x_b = R x_a + t, ‖t‖ = 1.

use nalgebra::{Matrix3, Vector3};

/// COLMAP's prior focal length for an image of unknown calibration: 1.2 × the longer side
/// (`ImageReader`'s `default_focal_length_factor`).
pub const PRIOR_FOCAL_FACTOR: f64 = 1.2;

/// Points farther than this many baselines from the cameras count as at infinity (no
/// cheirality vote), as in COLMAP's `kMaxDepth`-style filter of the pose from E.
const MAX_DEPTH_BASELINES: f64 = 1000.0;

/// What an incremental mapper needs from a pair to start a model there (COLMAP's
/// `IncrementalMapperOptions::init_*`, pycolmap 4.2.1 defaults).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct InitCriteria {
    /// `init_min_num_inliers` (100).
    pub min_inliers: usize,
    /// `init_min_tri_angle`, degrees (16).
    pub min_tri_angle_deg: f64,
    /// `init_max_forward_motion` (0.95): |t_z| of the unit translation must stay below it.
    pub max_forward_motion: f64,
}

impl Default for InitCriteria {
    fn default() -> Self {
        InitCriteria {
            min_inliers: 100,
            min_tri_angle_deg: 16.0,
            max_forward_motion: 0.95,
        }
    }
}

impl InitCriteria {
    /// Relaxation steps COLMAP's pipeline takes when no pair qualifies: it halves the inliers,
    /// then the angle, twice (100/16° → 50/16° → 50/8° → 25/8° → 25/4°); forward motion is
    /// never relaxed.
    pub const RELAXATIONS: usize = 4;

    /// These criteria after `step` of COLMAP's relaxations (0 = as given).
    pub fn relaxed(&self, step: usize) -> InitCriteria {
        let halvings_inl = step.div_ceil(2).min(2) as u32;
        let halvings_ang = (step / 2).min(2) as i32;
        InitCriteria {
            min_inliers: self.min_inliers >> halvings_inl,
            min_tri_angle_deg: self.min_tri_angle_deg / 2f64.powi(halvings_ang),
            max_forward_motion: self.max_forward_motion,
        }
    }

    /// The first relaxation step at which COLMAP's mapper would start from this pair, if any.
    pub fn level(&self, inliers: usize, pose: Option<&TwoViewPose>) -> Option<usize> {
        (0..=Self::RELAXATIONS).find(|&k| self.relaxed(k).accepts(inliers, pose))
    }

    /// Whether a pair with `inliers` and `pose` meets every criterion.
    pub fn accepts(&self, inliers: usize, pose: Option<&TwoViewPose>) -> bool {
        pose.is_some_and(|p| {
            inliers >= self.min_inliers
                && p.tri_angle_deg >= self.min_tri_angle_deg
                && p.forward_motion < self.max_forward_motion
        })
    }
}

/// Relative pose of image b with respect to image a, and the baseline it gives.
#[derive(Debug, Clone, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct TwoViewPose {
    /// Rotation, row-major (x_b = R x_a + t).
    pub rotation: [f64; 9],
    /// Unit translation.
    pub translation: [f64; 3],
    /// Median triangulation angle of the inliers in front of both cameras, degrees (0 if none).
    pub tri_angle_deg: f64,
    /// |t_z|: 1 = pure forward motion along b's optical axis (COLMAP rejects > 0.95 as a start).
    pub forward_motion: f64,
    /// Inliers triangulated in front of both cameras (and closer than 1 000 baselines).
    pub in_front: usize,
    /// Triangulation angle of each inlier in input order, degrees; 0 for points behind a camera
    /// or at infinity.
    pub point_angles_deg: Vec<f32>,
}

impl TwoViewPose {
    /// Rotation angle of R, degrees.
    pub fn rotation_deg(&self) -> f64 {
        let r = &self.rotation;
        let c = ((r[0] + r[4] + r[8] - 1.0) / 2.0).clamp(-1.0, 1.0);
        c.acos().to_degrees()
    }
}

/// The four (R, t) factorisations of an essential matrix (Hartley & Zisserman 9.6.2).
fn decompositions(e: &Matrix3<f64>) -> Option<[(Matrix3<f64>, Vector3<f64>); 4]> {
    let svd = e.svd(true, true);
    let (mut u, mut vt) = (svd.u?, svd.v_t?);
    if u.determinant() < 0.0 {
        u = -u;
    }
    if vt.determinant() < 0.0 {
        vt = -vt;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let r1 = u * w * vt;
    let r2 = u * w.transpose() * vt;
    let t = u.column(2).into_owned();
    let n = t.norm();
    if !(n.is_finite() && n > 1e-12) {
        return None;
    }
    let t = t / n;
    Some([(r1, t), (r1, -t), (r2, t), (r2, -t)])
}

/// Triangulates the correspondence (normalised coordinates) by the midpoint of the two rays;
/// returns the point in a's frame and its depths in a and b, or `None` for parallel rays.
fn triangulate(
    r: &Matrix3<f64>,
    t: &Vector3<f64>,
    xa: [f64; 2],
    xb: [f64; 2],
) -> Option<(Vector3<f64>, f64, f64)> {
    let da = Vector3::new(xa[0], xa[1], 1.0);
    // Ray of b in a's frame: from C_b = −Rᵀt along Rᵀ x_b.
    let cb = -(r.transpose() * t);
    let db = r.transpose() * Vector3::new(xb[0], xb[1], 1.0);
    // Minimise ‖λa·da − (cb + λb·db)‖².
    let (aa, ab, bb) = (da.dot(&da), da.dot(&db), db.dot(&db));
    let det = aa * bb - ab * ab;
    if det.abs() < 1e-12 * aa * bb {
        return None;
    }
    let (pa, pb) = (da.dot(&cb), db.dot(&cb));
    let la = (bb * pa - ab * pb) / det;
    let lb = (ab * pa - aa * pb) / det;
    let x = (da * la + cb + db * lb) * 0.5;
    let depth_b = (r * x + t)[2];
    Some((x, x[2], depth_b))
}

/// Angle at X between the rays to the two camera centres, degrees, folded to ≤ 90° as COLMAP's
/// `CalculateTriangulationAngle` does.
fn tri_angle(x: &Vector3<f64>, cb: &Vector3<f64>) -> f64 {
    let (ra, rb) = (x.norm(), (x - cb).norm());
    if ra < 1e-12 || rb < 1e-12 {
        return 0.0;
    }
    let c = ((ra * ra + rb * rb - cb.norm_squared()) / (2.0 * ra * rb)).clamp(-1.0, 1.0);
    let a = c.acos().to_degrees();
    a.min(180.0 - a)
}

/// The pose from E (x_bᵀ E x_a = 0) that puts most correspondences `na`, `nb` (normalised
/// coordinates, K⁻¹ applied) in front of both cameras, with the triangulation angles of those
/// points. `None` for a degenerate E or fewer than one point in front under every factorisation.
pub fn pose_from_essential(
    e: &Matrix3<f64>,
    na: &[[f64; 2]],
    nb: &[[f64; 2]],
) -> Option<TwoViewPose> {
    let mut best: Option<(usize, Matrix3<f64>, Vector3<f64>)> = None;
    for (r, t) in decompositions(e)? {
        let front = na
            .iter()
            .zip(nb)
            .filter(|(a, b)| in_front(&r, &t, **a, **b).is_some())
            .count();
        if best.as_ref().is_none_or(|b| front > b.0) {
            best = Some((front, r, t));
        }
    }
    let (front, r, t) = best?;
    if front == 0 {
        return None;
    }
    let cb = -(r.transpose() * t);
    let point_angles_deg: Vec<f32> = na
        .iter()
        .zip(nb)
        .map(|(a, b)| in_front(&r, &t, *a, *b).map_or(0.0, |x| tri_angle(&x, &cb) as f32))
        .collect();
    let mut front_angles: Vec<f64> = na
        .iter()
        .zip(nb)
        .zip(&point_angles_deg)
        .filter(|((a, b), _)| in_front(&r, &t, **a, **b).is_some())
        .map(|(_, &x)| f64::from(x))
        .collect();
    let tri_angle_deg = median(&mut front_angles);
    let mut rotation = [0.0; 9];
    for i in 0..3 {
        for j in 0..3 {
            rotation[i * 3 + j] = r[(i, j)];
        }
    }
    Some(TwoViewPose {
        rotation,
        translation: [t[0], t[1], t[2]],
        tri_angle_deg,
        forward_motion: t[2].abs(),
        in_front: front,
        point_angles_deg,
    })
}

/// The triangulated point when it lies in front of both cameras and within the depth bound.
fn in_front(r: &Matrix3<f64>, t: &Vector3<f64>, a: [f64; 2], b: [f64; 2]) -> Option<Vector3<f64>> {
    let (x, za, zb) = triangulate(r, t, a, b)?;
    (za > 0.0 && zb > 0.0 && za < MAX_DEPTH_BASELINES && zb < MAX_DEPTH_BASELINES).then_some(x)
}

/// Median of `v` (mean of the middle two for even lengths); 0 for an empty slice.
pub fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        (v[m - 1] + v[m]) / 2.0
    }
}

/// Pixel coordinates → normalised coordinates with K⁻¹.
pub fn normalise(k_inv: &Matrix3<f64>, p: &[[f64; 2]]) -> Vec<[f64; 2]> {
    p.iter()
        .map(|q| {
            let v = k_inv * Vector3::new(q[0], q[1], 1.0);
            [v[0] / v[2], v[1] / v[2]]
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn skew(t: &Vector3<f64>) -> Matrix3<f64> {
        Matrix3::new(0.0, -t[2], t[1], t[2], 0.0, -t[0], -t[1], t[0], 0.0)
    }

    /// 3-D points (camera a's frame) and their normalised projections in a and in b.
    type Scene = (Vec<Vector3<f64>>, Vec<[f64; 2]>, Vec<[f64; 2]>);

    /// Random points in front of camera a (depth 4–8), projected into both cameras in
    /// normalised coordinates (the shared generator with K = I, no noise, no outliers).
    fn scene(r: &Matrix3<f64>, t: &Vector3<f64>, n: usize, seed: u64) -> Scene {
        let spec = crate::synthetic::SceneSpec {
            n,
            depth: (4.0, 8.0),
            extent: (2.0, 1.5),
            k: Matrix3::identity(),
            rotation: *r,
            translation: *t,
            ..Default::default()
        };
        let s = crate::synthetic::two_view(&spec, seed);
        (s.points, s.a, s.b)
    }

    fn true_angle(x: &Vector3<f64>, cb: &Vector3<f64>) -> f64 {
        let (u, v) = (x.normalize(), (x - cb).normalize());
        u.dot(&v).clamp(-1.0, 1.0).acos().to_degrees()
    }

    #[test]
    fn recovers_pose_and_triangulation_angle_of_a_synthetic_pair() {
        let r = *Rotation3::from_euler_angles(0.05, -0.3, 0.02).matrix();
        let t_true = Vector3::new(-1.5, 0.2, 0.3);
        let (pts, a, b) = scene(&r, &t_true, 300, 7);
        // E of the unit translation, scaled arbitrarily (as a solver returns it).
        let e = skew(&t_true) * r * 3.7;
        let pose = pose_from_essential(&e, &a, &b).unwrap();
        assert_eq!(pose.in_front, 300);
        let got_r = Matrix3::from_row_slice(&pose.rotation);
        assert!((got_r - r).norm() < 1e-9, "rotation");
        let tu = t_true.normalize();
        let got_t = Vector3::from(pose.translation);
        assert!(
            (got_t - tu).norm() < 1e-9,
            "translation {got_t:?} vs {tu:?}"
        );
        assert!((pose.forward_motion - tu[2].abs()).abs() < 1e-9);
        // Direct computation of the median angle with the true geometry (scale-free).
        let cb = -(r.transpose() * t_true);
        let mut want: Vec<f64> = pts.iter().map(|x| true_angle(x, &cb)).collect();
        let want = median(&mut want);
        assert!(
            (pose.tri_angle_deg - want).abs() < 0.1,
            "{} vs {want}",
            pose.tri_angle_deg
        );
        assert!(want > 10.0, "the test scene has a real baseline: {want}");
        for (k, x) in pts.iter().enumerate() {
            let d = (f64::from(pose.point_angles_deg[k]) - true_angle(x, &cb)).abs();
            assert!(d < 0.01, "point {k}: {d}");
        }
    }

    #[test]
    fn sign_of_e_and_wrong_factorisations_do_not_matter() {
        let r = *Rotation3::from_euler_angles(-0.1, 0.2, 0.1).matrix();
        let t = Vector3::new(0.3, -0.1, 1.0); // mostly forward
        let (_, a, b) = scene(&r, &t, 100, 3);
        let p1 = pose_from_essential(&(skew(&t) * r), &a, &b).unwrap();
        let p2 = pose_from_essential(&(-(skew(&t) * r)), &a, &b).unwrap();
        assert_eq!(p1.in_front, 100);
        assert!((p1.tri_angle_deg - p2.tri_angle_deg).abs() < 1e-9);
        assert!(
            p1.forward_motion > 0.9,
            "forward motion: {}",
            p1.forward_motion
        );
        assert!(!InitCriteria::default().accepts(100, Some(&p1)));
    }

    #[test]
    fn pure_rotation_has_no_baseline_and_is_never_an_initial_pair() {
        let r = *Rotation3::from_euler_angles(0.02, 0.25, -0.05).matrix();
        // A tiny translation (what RANSAC's E carries for a rotation-only pair).
        let t = Vector3::new(1e-6, 0.0, 0.0);
        let (_, a, b) = scene(&r, &t, 200, 11);
        // Any direction for t: the factorisation of E from noise.
        let e = skew(&Vector3::new(1.0, 0.3, 0.1).normalize()) * r;
        let angle = pose_from_essential(&e, &a, &b).map_or(0.0, |p| p.tri_angle_deg);
        assert!(angle < 0.5, "pure rotation angle {angle}");
        let crit = InitCriteria::default();
        let pose = pose_from_essential(&e, &a, &b);
        assert!(!crit.accepts(200, pose.as_ref()));
        // And the real baseline version of the same rotation is accepted.
        let t = Vector3::new(-2.5, 0.1, 0.1);
        let (_, a, b) = scene(&r, &t, 200, 11);
        let pose = pose_from_essential(&(skew(&t) * r), &a, &b).unwrap();
        assert!(pose.tri_angle_deg > 16.0, "{}", pose.tri_angle_deg);
        assert!(crit.accepts(200, Some(&pose)));
        assert!(!crit.accepts(99, Some(&pose)), "too few inliers");
    }

    #[test]
    fn relaxation_follows_colmaps_pipeline() {
        let c = InitCriteria::default();
        let steps: Vec<(usize, f64)> = (0..=InitCriteria::RELAXATIONS)
            .map(|k| (c.relaxed(k).min_inliers, c.relaxed(k).min_tri_angle_deg))
            .collect();
        assert_eq!(
            steps,
            vec![(100, 16.0), (50, 16.0), (50, 8.0), (25, 8.0), (25, 4.0)]
        );
        let pose = |angle: f64, fwd: f64| TwoViewPose {
            tri_angle_deg: angle,
            forward_motion: fwd,
            ..Default::default()
        };
        assert_eq!(c.level(120, Some(&pose(20.0, 0.5))), Some(0));
        assert_eq!(c.level(60, Some(&pose(20.0, 0.5))), Some(1));
        assert_eq!(c.level(60, Some(&pose(9.0, 0.5))), Some(2));
        assert_eq!(c.level(30, Some(&pose(5.0, 0.5))), Some(4));
        assert_eq!(c.level(30, Some(&pose(3.0, 0.5))), None);
        assert_eq!(c.level(500, Some(&pose(40.0, 0.99))), None, "forward");
        assert_eq!(c.level(500, None), None);
    }

    #[test]
    fn degenerate_essential_matrix_gives_no_pose() {
        let a = [[0.0, 0.0]; 5];
        assert!(pose_from_essential(&Matrix3::zeros(), &a, &a).is_none());
    }
}
