#!/usr/bin/env python3
"""eval/imc_metric.py against the challenge host's own scorer, on the same hand-built submissions.

    .venv/bin/python -m eval.imc_host_check --host PATH/TO/metric.py [--random 40]

The host's `metric.py` (the IMC 2025 `imc25-utils` dataset) is not part of this repository and
never is: give its path. Its `score(gt_csv=, user_csv=, thresholds_csv=)` must return the
leaderboard score, or (score, {dataset: (score, mAA, clusterness)}). Every case is written as the
challenge's three CSV files (ground truth, submission, thresholds), scored by both, and compared per
dataset: the harmonic score, mAA and clusterness must agree to 1e-6, and the leaderboard figure
(100 × the mean over datasets) too. Exits 1 on any disagreement.

The hand-built cases cover what the two implementations could disagree on: a refit at one
threshold that beats another threshold's best, a scene lost whole (every photo an outlier), ground-
truth outliers inside a real cluster, two clusters tied on a scene's photos, unregistered photos
(no pose) inside a cluster, collinear camera centres (degenerate triplets), a scene split over two
clusters; then `--random` seeded random submissions of three scenes and an outlier set.
"""
import argparse
import importlib.util
import os
import sys
import tempfile

import numpy as np

from eval import imc_metric as im

THRESHOLDS = (0.025, 0.05, 0.1, 0.2, 0.5, 1.0)


def write_csvs(folder, gt, user, thresholds, dataset="d"):
    """The challenge's files of one dataset: gt {image: (scene, centre or None)} (rows only for
    posed photos and outliers), user {image: (cluster, centre or None)} in submission order."""
    def row(name, scene, c):
        if c is None:
            r, t = np.full(9, np.nan), np.full(3, np.nan)
        else:
            r, t = np.eye(3).ravel(), -np.asarray(c, dtype=float)  # centre = −Rᵀt = c
        return f"{dataset},{scene},{name},{';'.join(repr(float(x)) for x in r)},{';'.join(repr(float(x)) for x in t)}\n"

    head = "dataset,scene,image,rotation_matrix,translation_vector\n"
    paths = [os.path.join(folder, f) for f in ("gt.csv", "user.csv", "thresholds.csv")]
    with open(paths[0], "w") as f:
        f.write(head)
        f.writelines(row(n, s, c) for n, (s, c) in gt.items())
    with open(paths[1], "w") as f:
        f.write(head)
        f.writelines(row(n, s, c) for n, (s, c) in user.items())
    with open(paths[2], "w") as f:
        f.write("dataset,scene,thresholds\n")
        f.writelines(f"{dataset},{s},{';'.join(repr(float(x)) for x in th)}\n" for s, th in thresholds.items())
    return paths


def similarity_of(rng, c):
    """`c` (n × 3) under a random similarity: what a reconstruction's frame does to the centres."""
    q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    return rng.uniform(0.3, 3.0) * c @ q.T + rng.normal(size=3)


def scene(rng, prefix, n, spread=4.0, line=False):
    """{name: gt centre} of a scene of n photos (on a line when `line`)."""
    if line:
        return {f"{prefix}{k:02d}": np.array([k * 0.7, 0.0, 0.0]) for k in range(n)}
    return {f"{prefix}{k:02d}": rng.normal(scale=spread, size=3) for k in range(n)}


def posed(rng, gt_centres, noise, lost=()):
    """Submitted centres: the ground truth under a random similarity plus per-photo noise
    (a list, one scale per photo, or one for all); names in `lost` get no pose."""
    names = list(gt_centres)
    c = np.array([gt_centres[n] for n in names])
    sigma = np.broadcast_to(np.asarray(noise, dtype=float), (len(names),))
    c = similarity_of(rng, c + rng.normal(size=c.shape) * sigma[:, None])
    return {n: (None if n in lost else c[k]) for k, n in enumerate(names)}


def hand_built(seed=0):
    """(label, gt, user, thresholds) of each hand-built case."""
    rng = np.random.default_rng(seed)
    th = {}
    cases = []

    # Refits: heavy-tailed noise, so a refit on one threshold's inliers beats another's best.
    a = scene(rng, "a", 9)
    noise = [0.01, 0.02, 0.03, 0.05, 0.08, 0.15, 0.3, 0.6, 2.0]
    ua = posed(rng, a, noise)
    th = {"A": THRESHOLDS}
    cases.append(("refits", {n: ("A", c) for n, c in a.items()}, {n: ("c0", c) for n, c in ua.items()}, th))

    # A scene lost whole: its photos all outliers; another scene fine.
    b = scene(rng, "b", 6)
    ub = posed(rng, b, 0.02)
    gt = {**{n: ("A", c) for n, c in a.items()}, **{n: ("B", c) for n, c in b.items()}}
    user = {**{n: ("c0", c) for n, c in ua.items()}, **{n: ("outliers", None) for n in b}}
    cases.append(("lost scene", gt, user, {"A": THRESHOLDS, "B": THRESHOLDS}))
    # The same with the outliers first in the submission: the lost scene takes `outliers`.
    user = {**{n: ("outliers", None) for n in b}, **{n: ("c0", c) for n, c in ua.items()}}
    cases.append(("lost scene, outliers first", gt, user, {"A": THRESHOLDS, "B": THRESHOLDS}))

    # Ground-truth outliers inside a real cluster, and the submission's own outliers cluster first.
    o = {f"o{k}": None for k in range(4)}
    gt = {**{n: ("A", c) for n, c in a.items()}, **{n: ("outliers", np.zeros(3)) for n in o}}
    user = {"o0": ("outliers", None), **{n: ("c0", c) for n, c in ua.items()},
            **{n: ("c0", rng.normal(size=3)) for n in ("o1", "o2")}, "o3": ("c1", rng.normal(size=3))}
    cases.append(("outliers", gt, user, {"A": THRESHOLDS}))

    # Two clusters tied on a scene's photos (4 each): the higher mAA wins, then the first.
    c8 = scene(rng, "t", 8)
    u1 = posed(rng, dict(list(c8.items())[:4]), 0.01)
    u2 = posed(rng, dict(list(c8.items())[4:]), 0.3)
    gt = {n: ("T", c) for n, c in c8.items()}
    user = {**{n: ("c1", c) for n, c in u2.items()}, **{n: ("c0", c) for n, c in u1.items()}}
    cases.append(("tie", gt, user, {"T": THRESHOLDS}))
    same = posed(rng, dict(list(c8.items())[4:]), 0.01)
    user = {**{n: ("c1", c) for n, c in same.items()}, **{n: ("c0", c) for n, c in u1.items()}}
    cases.append(("exact tie", gt, user, {"T": THRESHOLDS}))

    # Unregistered photos inside a cluster: counted for clusterness, not registered.
    ua_lost = posed(rng, a, 0.02, lost={"a03", "a07"})
    cases.append(("unposed in a cluster", {n: ("A", c) for n, c in a.items()},
                  {n: ("c0", c) for n, c in ua_lost.items()}, {"A": THRESHOLDS}))

    # Collinear centres: every triplet is degenerate for the rotation.
    ln = scene(rng, "l", 7, line=True)
    cases.append(("collinear", {n: ("L", c) for n, c in ln.items()},
                  {n: ("c0", c) for n, c in posed(rng, ln, 0.01).items()}, {"L": THRESHOLDS}))

    # A scene split over two clusters, with a second scene in the larger one.
    s = scene(rng, "s", 10)
    us = posed(rng, s, 0.03)
    names = list(s)
    user = {**{n: ("c0", us[n]) for n in names[:6]}, **{n: ("c1", us[n]) for n in names[6:]},
            **{n: ("c0", c) for n, c in ub.items()}}
    gt = {**{n: ("S", c) for n, c in s.items()}, **{n: ("B", c) for n, c in b.items()}}
    cases.append(("split", gt, user, {"S": THRESHOLDS, "B": THRESHOLDS}))
    return cases


def random_case(seed):
    """Three scenes and outliers, clusters drawn at random (some photos moved, some lost)."""
    rng = np.random.default_rng(1000 + seed)
    gt, user, th = {}, {}, {}
    for k, label in enumerate("XYZ"):
        c = scene(rng, label.lower(), int(rng.integers(4, 10)), line=bool(rng.random() < 0.2))
        th[label] = tuple(np.sort(rng.uniform(0.01, 2.0, size=6)))
        noise = rng.choice([0.005, 0.05, 0.5, 3.0], size=len(c), p=[0.4, 0.3, 0.2, 0.1])
        u = posed(rng, c, noise, lost={n for n in c if rng.random() < 0.1})
        for n, x in c.items():
            gt[n] = (label, x)
            r = rng.random()
            cluster = f"c{k}" if r < 0.75 else ("outliers" if r < 0.85 else f"c{rng.integers(0, 4)}")
            user[n] = (cluster, None if cluster == "outliers" else u[n])
    for j in range(int(rng.integers(0, 4))):
        gt[f"out{j}"] = ("outliers", np.zeros(3))
        cluster = "outliers" if rng.random() < 0.5 else f"c{rng.integers(0, 4)}"
        user[f"out{j}"] = (cluster, None if cluster == "outliers" else rng.normal(size=3))
    order = list(user)
    rng.shuffle(order)
    return f"random {seed}", gt, {n: user[n] for n in order}, th


def host_scores(host, paths):
    out = host.score(gt_csv=paths[0], user_csv=paths[1], thresholds_csv=paths[2])
    if isinstance(out, tuple):
        return out
    return out, None


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--host", required=True, help="the host's metric.py (kept outside the repository)")
    ap.add_argument("--random", type=int, default=40, help="seeded random submissions after the hand-built ones")
    a = ap.parse_args()
    spec = importlib.util.spec_from_file_location("host_metric", a.host)
    host = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(host)
    worst, bad = 0.0, []
    cases = hand_built() + [random_case(s) for s in range(a.random)]
    print("| case | host score | vop score | host mAA | vop mAA | host clusterness | vop clusterness | |Δ| max |")
    print("|---|---|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as d:
        for label, gt, user, th in cases:
            paths = write_csvs(d, gt, user, th)
            board, per = host_scores(host, paths)
            # The host has no row for an unposed scene photo; vop's scorer drops those itself.
            mine = im.score_dataset({n: v for n, v in gt.items()}, user, th)
            ours = (mine["score"], mine["mAA"], mine["clusterness"])
            theirs = per["d"] if per else (board / 100.0, float("nan"), float("nan"))
            diffs = [abs(x - y) for x, y in zip(ours, theirs) if not np.isnan(y)]
            diffs.append(abs(im.leaderboard([mine["score"]]) - board) / 100.0)
            d_max = max(diffs)
            worst = max(worst, d_max)
            if d_max > 1e-6:
                bad.append(label)
            print(f"| {label} | {theirs[0]:.6f} | {ours[0]:.6f} | {theirs[1]:.6f} | {ours[1]:.6f} | "
                  f"{theirs[2]:.6f} | {ours[2]:.6f} | {d_max:.1e} |")
    print(f"\n{len(cases)} cases, largest difference {worst:.1e}; disagreeing: {', '.join(bad) or 'none'}")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
