"""Hand-made cases of the Image Matching Challenge 2025 score (eval/imc_metric.py), each with the
value worked out by hand in its comment. Run by scripts/test (pytest)."""
import numpy as np
import pytest

from eval.imc_metric import (OUTLIERS, leaderboard, register, scaled_thresholds, score_dataset,
                             similarity, submission_from_models)

# Thresholds as one scene's file would give them: the two smallest are skipped, L = 4 remain.
TH = [0.001, 0.002, 0.01, 0.05, 0.1, 0.5]  # well below the scenes' extent (≈ 7)
RNG = np.random.default_rng(7)
SCENE_A = RNG.normal(size=(5, 3)) * 5
SCENE_B = RNG.normal(size=(4, 3)) * 5


def moved(c, s=2.5, angle=0.7, t=(3.0, -1.0, 4.0)):
    """The centres in another frame: the similarity a reconstruction is free to choose."""
    ca, sa = np.cos(angle), np.sin(angle)
    r = np.array([[ca, -sa, 0], [sa, ca, 0], [0, 0, 1]])
    return (s * (r @ np.asarray(c).T)).T + np.asarray(t)


def gt_of(**scenes):
    out = {}
    for s, cs in scenes.items():
        for i, c in enumerate(cs):
            out[f"{s}_{i}"] = (s, c)
    return out


def score(gt, user):
    return score_dataset(gt, user, {s: TH for s, _ in gt.values()})


def test_similarity_is_recovered():
    s, r, t = similarity(SCENE_A, moved(SCENE_A))
    assert s == pytest.approx(2.5)
    err, keep = register(moved(SCENE_A), SCENE_A, TH)
    assert keep.all() and np.all(err < 1e-9)


def test_perfect_submission_scores_one():
    # 5 cameras, all within every threshold: each of L = 4 terms is 5 − 3 = 2, mAA = 8 / (4·2).
    gt = gt_of(a=SCENE_A)
    user = {im: ("c", moved(c)) for im, (_, c) in gt.items()}
    r = score(gt, user)
    assert (r["mAA"], r["clusterness"], r["score"]) == pytest.approx((1, 1, 1))


def test_outliers_in_a_cluster_lower_clusterness_only():
    # Two ground-truth outliers inside the cluster: clusterness 5/7, mAA 1,
    # score = 2·(5/7)·1 / (1 + 5/7) = 10/12.
    gt = gt_of(a=SCENE_A)
    gt.update({"x0": (OUTLIERS, None), "x1": (OUTLIERS, None)})
    user = {im: ("c", moved(c) if c is not None else np.zeros(3)) for im, (_, c) in gt.items()}
    r = score(gt, user)
    assert r["clusterness"] == pytest.approx(5 / 7)
    assert r["mAA"] == pytest.approx(1)
    assert r["score"] == pytest.approx(10 / 12)


def test_a_wrong_camera_and_an_unregistered_one_count_alike():
    # 4 of 5 cameras right: each term 4 − 3 = 1, mAA = 4 / 8 = 0.5, clusterness 1, score 2/3 —
    # whether the fifth is far off or not registered at all (in the cluster, no pose).
    gt = gt_of(a=SCENE_A)
    far = {im: ("c", moved(c)) for im, (_, c) in gt.items()}
    far["a_4"] = ("c", far["a_4"][1] + 100)
    unreg = dict(far)
    unreg["a_4"] = ("c", None)
    for user in (far, unreg):
        r = score(gt, user)
        assert (r["mAA"], r["clusterness"], r["score"]) == pytest.approx((0.5, 1, 2 / 3))
    # Unregistered photos put with the outliers instead: no longer in the cluster, same score.
    unreg["a_4"] = (OUTLIERS, None)
    assert score(gt, unreg)["score"] == pytest.approx(2 / 3)


def test_two_scenes_in_one_cluster():
    # Both scenes take the one cluster: clusterness (5 + 4) / (9 + 9) = 0.5. Each scene is aligned
    # on its own cameras, both exact: a = 4·2 + 4·1 = 12 over 4·(9 − 2·3) = 12, mAA 1; score 2/3.
    gt = gt_of(a=SCENE_A, b=SCENE_B)
    user = {im: ("c", moved(c) if s == "a" else moved(c, 0.3, -1.1, (9, 9, 9)))
            for im, (s, c) in gt.items()}
    r = score(gt, user)
    assert r["matches"] == {"a": "c", "b": "c"}
    assert (r["mAA"], r["clusterness"], r["score"]) == pytest.approx((1, 0.5, 2 / 3))


def test_greedy_takes_the_cluster_with_more_photos():
    # Scene a split 3 + 2: the 3-photo cluster is taken; 3 − 3 = 0 in every term, mAA 0, score 0
    # although clusterness is 1 (the harmonic mean punishes either side).
    gt = gt_of(a=SCENE_A)
    user = {im: ("big" if i < 3 else "small", moved(c)) for i, (im, (_, c)) in enumerate(gt.items())}
    r = score(gt, user)
    assert r["matches"] == {"a": "big"}
    assert (r["clusterness"], r["mAA"], r["score"]) == pytest.approx((1, 0, 0))


def test_a_photo_without_reference_pose_is_not_scored():
    # 6 photos, 5 with a reference pose: the sixth has no row in the challenge's ground truth, so
    # it is dropped from both sides: clusterness 5/5 and mAA 1, wherever it was put.
    gt = gt_of(a=SCENE_A)
    gt["a_extra"] = ("a", None)
    user = {im: ("c", moved(c) if c is not None else np.zeros(3)) for im, (_, c) in gt.items()}
    r = score(gt, user)
    assert (r["mAA"], r["clusterness"]) == pytest.approx((1, 1)) and r["unscored"] == ["a_extra"]
    user["a_extra"] = ("d", np.zeros(3))  # alone in a cluster of its own: still nothing
    assert score(gt, user)["clusterness"] == pytest.approx(1)


def test_the_scale_is_the_ratio_of_rms_spreads():
    # x stretched by 2, y kept: RMS spreads 1 and √(10/4) → s = √2.5 ≈ 1.581, where Umeyama's
    # least-squares scale would be trace(diag(4, 2, 0)) / 4 = 1.5.
    src = np.array([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]])
    dst = src * np.array([2.0, 1.0, 1.0])
    s, r, t = similarity(src, dst)
    assert s == pytest.approx(np.sqrt(2.5)) and r == pytest.approx(np.eye(3)) and t == pytest.approx(0)


def test_a_refit_counts_at_every_threshold():
    # Six cameras, two far off. At 0.002 no triplet's model holds three cameras, so no refit is
    # made there; the refit made on the 0.05 threshold's inliers is tested at 0.002 too and holds
    # camera 4 (0.0015 off): that threshold counts 1, where testing each refit only at its own
    # threshold leaves it at 0 (the challenge tests every refit at every threshold).
    import itertools
    g = np.array([[0.1257, -0.1321, 0.6404], [0.1049, -0.5357, 0.3616], [1.304, 0.9471, -0.7037],
                  [-1.2654, -0.6233, 0.0413], [-2.325, -0.2188, -1.2459], [-0.7323, -0.5443, -0.3163]])
    u = np.array([[0.0951, 0.1239, 1.0859], [-0.2455, -0.0948, 0.7724], [1.3221, 0.949, -0.7186],
                  [-1.2839, -0.6324, 0.0457], [-2.3452, -0.223, -1.2491], [-0.7215, -0.54, -0.3092]])
    th = np.array(TH)
    for tri in itertools.combinations(range(6), 3):
        s, r, t = similarity(u[list(tri)], g[list(tri)])
        assert (np.linalg.norm((s * (r @ u.T)).T + t - g, axis=1) < 0.002).sum() < 3
    err, _ = register(u, g, th)
    counts = (err < th[None, :]).sum(0)
    assert counts[1] == 1 and err[4, 1] < 0.002, counts
    assert err[:, 1] == pytest.approx(err[:, 3]), "0.002 took the refit made at 0.05"


def test_clusters_take_part_in_submission_order_outliers_included():
    # Scene a (5 photos) is lost whole: all of it submitted as outliers; scene b (4) is cluster c,
    # exact. a shares no photo with any cluster, so the first candidate in submission order wins.
    # b's mAA numerator: 4 terms of 4 − 3 = 1.
    gt = gt_of(a=SCENE_A, b=SCENE_B)
    a_first = {im: (OUTLIERS, None) if s == "a" else ("c", moved(c)) for im, (s, c) in gt.items()}
    r = score(gt, a_first)  # candidates [outliers, c]: a takes outliers, which adds no size
    assert r["matches"]["a"] == OUTLIERS
    # ... and, as in the host's table, none of a's 5 photos to mAA's denominator, while both
    # scenes' 3 stay deducted: 4·(4 − 2·3) < 0 → mAA 0 (eval/imc_host_check.py, the host agrees).
    assert (r["clusterness"], r["mAA"], r["score"]) == pytest.approx((1, 0, 0))
    b_first = dict(sorted(a_first.items(), key=lambda kv: not kv[0].startswith("b")))
    r = score(gt, b_first)  # candidates [c, outliers]: a takes c, whose 4 photos count: 4 / 8
    assert r["matches"]["a"] == "c"  # and a's 5 photos count: 4 over 4·(9 − 2·3) = 12 → 1/3
    assert (r["clusterness"], r["mAA"], r["score"]) == pytest.approx((0.5, 1 / 3, 0.4))


def test_a_collection_is_reported_as_the_leaderboard_does():
    assert leaderboard([0.5, 1.0]) == pytest.approx(75.0)


def test_models_become_clusters():
    images = ["p", "q", "r"]
    sub = submission_from_models(images, [{"p": np.zeros(3), "q": np.ones(3)}, {"q": np.ones(3)}])
    assert sub["p"][0] == sub["q"][0] == "model_0" and sub["r"] == (OUTLIERS, None)


def test_thresholds_scale_with_the_scene():
    th = scaled_thresholds(SCENE_A)
    assert scaled_thresholds(SCENE_A * 10) == pytest.approx(th * 10)


def test_refuses_a_submission_missing_photos():
    gt = gt_of(a=SCENE_A)
    with pytest.raises(ValueError):
        score(gt, {"a_0": ("c", None)})


def test_a_lost_scene_taking_outliers_can_lift_map_as_the_host_does():
    # Scene a (5) lost, its photos first in the submission as outliers; scene b (9 exact photos,
    # cluster c). b's numerator: 4 terms of 9 − 3 = 6 → 24. The host drops a's 5 photos from the
    # denominator but deducts 3 for each scene: 4·(9 − 6) = 12 → mAA 2 (above 1: the host's rule).
    b9 = RNG.normal(size=(9, 3)) * 5
    gt = gt_of(a=SCENE_A, b=b9)
    user = {im: (OUTLIERS, None) if s == "a" else ("c", moved(c)) for im, (s, c) in gt.items()}
    r = score(gt, user)
    assert r["matches"]["a"] == OUTLIERS
    assert (r["clusterness"], r["mAA"]) == pytest.approx((1, 2))
