"""The Image Matching Challenge 2025 score of a clustered, posed submission (issue 37).

A *submission* gives every photo of a dataset a cluster label (or the label ``outliers``) and,
when the photo is registered, a camera centre. The *ground truth* gives every photo its scene (or
``outliers``) and, where known, its camera centre. Per dataset:

1. For every ground-truth scene S and every submitted cluster C (neither ``outliers``): the photos
   of S that C holds are aligned to the ground truth by a similarity transform, found by the
   challenge's RANSAC over camera-centre triplets, one best model per threshold (`register`);
   ``mAA(S, C)`` = Σ_th max(0, #(err < th) − 3) / (L · (m − 3)) over the thresholds after the two
   smallest (L of them), m = the posed photos of S.
2. Greedy matching: S takes the cluster holding the most of its photos, ties broken by the higher
   mAA, then by the first cluster. Several scenes may take the same cluster (the challenge's rule).
3. clusterness = Σ_S |S ∩ C_S| / Σ_S |C_S| (pooled over the scenes: a precision);
   mAA = Σ_S a_S / (L · (Σ_S m_S − 3 · #scenes)), a_S the numerator of step 1 (pooled: a recall).
4. score = harmonic mean of mAA and clusterness; a collection's score = the mean over datasets.

This follows the challenge's published scoring (its metric source, read through the search tools:
``score()``, ``register_by_Horn``, ``affine_matrix_from_points``, ``mAA_on_cameras``,
``get_clusterness_score``, ``get_mAA_score``, with its defaults ``inl_cf=0``, ``strict_cf=-1``,
``skip_top_thresholds=2``, ``to_dec=3``, ``combo_mode='harmonic'``). Written anew, and agreeing
with it on these points:

- Every refit (on one threshold's inliers) is tested at every threshold and replaces any
  threshold's best model it beats (more inliers, or as many with a smaller sum of squared errors
  over all cameras).
- The similarity's scale is the ratio of RMS spreads √(Σ‖y′‖² / Σ‖x′‖²) about the centroids, not
  Umeyama's least-squares scale; its rotation the least-squares one (Kabsch's SVD; the challenge
  takes Horn's quaternion for triplets, the same rotation).
- Errors are compared squared against squared thresholds, as there.
- Clusters take part in submission order (first appearance), the submission's ``outliers``
  included as a candidate that holds nothing: when a scene shares no photo with any cluster, the
  first candidate wins, and only a real cluster then adds its size to clusterness's denominator.
- A scene whose best candidate is the submission's ``outliers`` (it comes first and no real
  cluster holds any of the scene's photos) adds nothing to mAA's denominator but its 3 deducted
  photos, as the host's table leaves it at zero.
- A photo of a scene without a reference pose is not scored at all (the challenge's ground truth
  has no row for it): it is dropped from the ground truth and the submission alike.
- :func:`leaderboard` reports a collection as the challenge does, 100 × the mean over datasets.

Where vop still differs: thresholds. The challenge's are absolute, per scene, in ground-truth
units (metres where the scale is known); ``score_dataset`` takes any, and `scaled_thresholds`
gives fractions of the scene's extent for a pseudo-ground truth, which has no metric scale.
"""
import itertools

import numpy as np

OUTLIERS = "outliers"
SKIP_TOP_THRESHOLDS = 2
TO_DEC = 3
# Threshold fractions of a scene's extent (`scaled_thresholds`): six, as the challenge's files
# have; the two smallest are skipped by the scoring, as there.
THRESHOLD_FRACTIONS = (0.002, 0.005, 0.01, 0.02, 0.05, 0.1)


def scaled_thresholds(centres, fractions=THRESHOLD_FRACTIONS):
    """Thresholds for a scene: `fractions` of its extent, the median distance of its
    ground-truth camera centres (n × 3, NaN rows ignored) from their centroid."""
    c = np.asarray([x for x in centres if np.all(np.isfinite(x))], dtype=float)
    if len(c) < 2:
        return np.asarray(fractions, dtype=float)
    extent = float(np.median(np.linalg.norm(c - c.mean(0), axis=1)))
    return extent * np.asarray(fractions, dtype=float)


def similarity(src, dst):
    """The similarity (s, R, t) with dst ≈ s·R·src + t the challenge fits (rows are points): R the
    least-squares rotation (Kabsch), s the ratio of the RMS spreads about the centroids."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    x, y = src - mu_s, dst - mu_d
    u, _sv, vt = np.linalg.svd(y.T @ x)
    d = np.ones(3)
    if np.linalg.det(u @ vt) < 0:
        d[2] = -1
    r = u @ np.diag(d) @ vt
    var = (x ** 2).sum()
    s = float(np.sqrt((y ** 2).sum() / var)) if var > 0 else 1.0
    return s, r, mu_d - s * r @ mu_s


def _squared_errors(model, src, dst):
    s, r, t = model
    return (((s * (r @ src.T)).T + t - dst) ** 2).sum(1)


def register(user, gt, thresholds):
    """Camera-centre errors (n × T) of the best similarity per threshold, the challenge's RANSAC:
    every triplet gives a model; for each threshold where it has ≥ 3 inliers the model is refit on
    them (once per inlier set), and the refit is tested at every threshold: it replaces a
    threshold's best when it has more inliers there, or as many with a smaller sum of squared
    errors over all cameras. Rows whose submitted centre is not finite are left out
    (unregistered photos). Returns (errors of the kept rows, mask of kept rows)."""
    user, gt = np.asarray(user, dtype=float), np.asarray(gt, dtype=float)
    keep = np.all(np.isfinite(user), axis=1) & np.all(np.isfinite(gt), axis=1)
    u, g = user[keep], gt[keep]
    th2 = np.asarray(thresholds, dtype=float) ** 2
    n, k = len(u), len(th2)
    best_err = np.full((n, k), np.inf)
    best_inl = np.zeros(k, dtype=int)
    best_sum = np.full(k, np.inf)
    tried = set()
    for tri in itertools.combinations(range(n), 3):
        inl = _squared_errors(similarity(u[list(tri)], g[list(tri)]), u, g)[:, None] < th2[None, :]
        for col in range(k):
            if inl[:, col].sum() < 3:
                continue
            key = inl[:, col].tobytes()
            if key in tried:
                continue  # the same refit, already tested at every threshold
            tried.add(key)
            e2 = _squared_errors(similarity(u[inl[:, col]], g[inl[:, col]]), u, g)
            counts, total = (e2[:, None] < th2[None, :]).sum(0), float(e2.sum())
            better = (counts > best_inl) | ((counts == best_inl) & (total < best_sum))
            best_inl[better], best_sum[better] = counts[better], total
            best_err[:, better] = np.sqrt(e2)[:, None]
    return best_err, keep


def maa_numerator(err, thresholds, skip=SKIP_TOP_THRESHOLDS, to_dec=TO_DEC):
    """Σ over the thresholds after the `skip` smallest of max(0, #(err < th) − to_dec)."""
    th = np.asarray(thresholds, dtype=float)[skip:]
    if len(err) == 0:
        return 0.0
    hits = (np.asarray(err)[:, skip:] < th[None, :]).sum(0)
    return float(np.maximum(hits - to_dec, 0).sum())


def score_dataset(gt, user, thresholds):
    """The challenge's score of one dataset.

    gt: {image: (scene, centre or None)}; user: {image: (cluster, centre or None)}, the same
    images, in submission order; thresholds: {scene: sequence}. Returns {"score", "mAA",
    "clusterness", "matches": {scene: cluster or None}, "unscored": [images]}."""
    if set(gt) != set(user):
        missing, extra = sorted(set(gt) - set(user)), sorted(set(user) - set(gt))
        raise ValueError(f"submission and ground truth differ: missing {missing[:3]}, extra {extra[:3]}")
    # A scene's photo without a reference pose has no row in the challenge's ground truth.
    unscored = sorted(im for im, (s, c) in gt.items() if s != OUTLIERS and c is None)
    gt = {im: v for im, v in gt.items() if im not in set(unscored)}
    user = {im: v for im, v in user.items() if im in gt}
    nan = np.full(3, np.nan)
    centre = lambda c: nan if c is None else np.asarray(c, dtype=float)  # noqa: E731
    scenes, clusters = {}, {}
    for im, (s, _) in gt.items():
        scenes.setdefault(s, []).append(im)
    for im, (c, _) in user.items():
        clusters.setdefault(c, []).append(im)  # first appearance: the submission's order
    scenes.pop(OUTLIERS, None)
    lt = None
    n_best, size_best, a_total, m_total, chosen = 0, 0, 0.0, 0, {}
    for s in sorted(scenes):
        th = np.asarray(thresholds[s], dtype=float)
        lt = len(th) - SKIP_TOP_THRESHOLDS
        m = len(scenes[s])
        best = None  # (n, mAA, -index, a, size)
        for j, (c, imgs) in enumerate(clusters.items()):
            n, a, size = 0, 0.0, 0
            if c != OUTLIERS:  # a candidate that holds nothing, as in the challenge's table
                members = set(imgs)
                common = [im for im in scenes[s] if im in members]
                n, size = len(common), len(imgs)
                if len(common) >= 3:
                    err, _ = register([centre(user[im][1]) for im in common],
                                      [centre(gt[im][1]) for im in common], th)
                    a = maa_numerator(err, th)
            maa = a / (lt * (m - TO_DEC)) if a > 0 else 0.0
            cand = (n, maa, -j, a, size)
            if best is None or cand[:3] > best[:3]:
                best = cand
        if best is None:
            chosen[s] = None
            m_total += m
            continue
        chosen[s] = list(clusters)[-best[2]]
        # The host's table has no entry for a scene matched to `outliers`: its photos leave mAA's
        # denominator, while its 3 deducted photos stay (so a lost scene can lift mAA, even
        # above 1; eval/imc_host_check.py shows the host doing it).
        if chosen[s] != OUTLIERS:
            m_total += m
        n_best += best[0]
        size_best += best[4]
        a_total += best[3]
    clusterness = n_best / size_best if size_best else 0.0
    denom = max(0, (lt or 0) * (m_total - TO_DEC * len(scenes)))
    maa = a_total / denom if denom > 0 else 0.0
    score = 2 * maa * clusterness / (maa + clusterness) if maa + clusterness > 0 else 0.0
    return {"score": score, "mAA": maa, "clusterness": clusterness, "matches": chosen, "unscored": unscored}


def leaderboard(scores):
    """A collection's score as the challenge reports it: 100 × the mean of its datasets' scores."""
    return 100.0 * float(np.mean(scores)) if len(scores) else 0.0


def submission_from_models(images, models):
    """A COLMAP run as a submission: each model is a cluster (its registered photos with their
    camera centres), every photo no model registered is an outlier. A photo in two models goes
    to the larger one. `models` is a list of {image: centre}."""
    out = {im: (OUTLIERS, None) for im in images}
    for k, m in sorted(enumerate(models), key=lambda km: (-len(km[1]), km[0]), reverse=True):
        for im, c in m.items():
            out[im] = (f"model_{k}", c)
    return out


def centres_of(rec):
    """{image name: camera centre} of a pycolmap reconstruction's registered images."""
    out = {}
    for img in rec.images.values():
        if img.has_pose:
            p = img.cam_from_world()
            r = p.rotation.matrix()
            out[img.name] = -r.T @ np.asarray(p.translation)
    return out
