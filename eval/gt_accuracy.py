#!/usr/bin/env python3
"""Poses against real ground truth, scored the way two-view papers score them (issue 55).

    .venv/bin/python -m eval.gt_accuracy [--sets strecha_fountain_p11,strecha_herzjesu_p25]
        [--perms 3] [--seeds 5] [--methods exhaustive,vocabtree,baseline,pairs,database,reconstruct]

Every set with a `gt_cameras.txt` is copied under `--perms` name permutations (eval/name_matrix's:
p0 = the original names, odd = shuffled flat names, even ≥ 2 = shuffled names in sub-folders), each
with its own COLMAP SIFT extraction (8 192 features, shared with eval/name_matrix). Per method one
matching (two-view RANSAC seed 0), then the mapper on `--seeds` seeds, 2 threads, default options,
as users run `colmap mapper`:

- exhaustive: every pair (`match_exhaustive`).
- vocabtree: COLMAP's `vocab_tree_retriever` (apt's `colmap`; pycolmap has no tree builder and no
  tree can be downloaded here), 20 images per query, a 4 096-word tree from the set's own photos
  (eval/imc's; a tree from the same photos is optimistic against a generic one).
- baseline: the organisers' shortlist, each photo's 20 nearest by global descriptor (vop's).
- pairs: `vop pairs IMAGES` with its defaults, then `match_image_pairs`.
- database: `vop pairs --database`: vop's own features and verified matches, no COLMAP matching.
- reconstruct: `vop.reconstruct(IMAGES, OUT, seed=S, database=base.db)`, whole per seed.

Scored against every pair of ground-truth photos, so that a run cannot pass by registering less:
a pair's error is the larger of its relative-rotation error and the angle between its relative
translation directions, in the model holding most of the set's photos; a pair with a photo outside
that model counts as 180°. Pose AUC@{1, 3, 5}° is the area under that error's recall curve up to
the threshold (eval/pose_auc's `auc`). Also per run: the median relative-rotation and translation
error over the pairs the model holds, the worst photo (its median rotation error to the others),
the mean reprojection error. Every pair's errors are in docs/evaluation/gt_accuracy.json; the
table (docs/evaluation/gt_accuracy.md) pools the runs of each method.
"""
import argparse
import json
import os
import shutil
import time

import numpy as np

from eval import common as ce
from eval import imc
from eval import name_matrix as nm
from eval import no_scene_lost as nsl
from eval.common import DATA, ROOT
from eval.pose_auc import auc

OUT = os.path.join(ROOT, "docs", "evaluation", "gt_accuracy")
METHODS = ["exhaustive", "vocabtree", "baseline", "pairs", "database", "reconstruct"]
AUC_DEG = (1, 3, 5)
LOST = 180.0


def _angle(a, b):
    c = float(np.dot(a, b) / max(1e-12, np.linalg.norm(a) * np.linalg.norm(b)))
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def poses(model, rename):
    """{original name: (R, t)} of `model`'s registered photos."""
    est = {}
    for img in model.images.values() if model is not None else ():
        if img.has_pose:
            p = img.cam_from_world()
            est[rename.get(img.name, img.name)] = (p.rotation.matrix(), np.asarray(p.translation))
    return est


def pair_errors(est, gt):
    """{(a, b): (rotation °, translation direction °)} over every pair of `gt`'s photos; a pair
    with a photo `est` ({name: (R, t)}) does not hold gets (LOST, LOST)."""
    names = sorted(gt)
    out = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            if a not in est or b not in est:
                out[(a, b)] = (LOST, LOST)
                continue
            (ra, ta), (rb, tb) = est[a], est[b]
            (ga, gta), (gb, gtb) = gt[a], gt[b]
            r_est, r_gt = rb @ ra.T, gb @ ga.T
            rot = _angle_of_rotation(r_est.T @ r_gt)
            trans = _angle(tb - r_est @ ta, gtb - r_gt @ gta)
            out[(a, b)] = (rot, trans)
    return out


def _angle_of_rotation(r):
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1))))


def worst_photo(errs):
    """(the largest over photos of its median rotation error to the other held photos, who)."""
    per = {}
    for (a, b), (r, _) in errs.items():
        if r < LOST:
            per.setdefault(a, []).append(r)
            per.setdefault(b, []).append(r)
    return max((float(np.median(v)), n) for n, v in per.items())


def score(model, rename, gt):
    """The row of one run: AUCs over every ground-truth pair, medians over the pairs held."""
    errs = pair_errors(poses(model, rename), gt)
    worst_pair = [max(r, t) for r, t in errs.values()]
    held = [(r, t) for r, t in errs.values() if r < LOST]
    row = {"auc": [round(100 * auc(worst_pair, t), 2) for t in AUC_DEG],
           "pairs_scored": len(errs), "pairs_held": len(held),
           "errors": {f"{a} {b}": [round(r, 4), round(t, 4)] for (a, b), (r, t) in sorted(errs.items())}}
    if len(held) >= 3:
        row["median_rot_deg"] = round(float(np.median([r for r, _ in held])), 4)
        row["median_trans_deg"] = round(float(np.median([t for _, t in held])), 4)
        worst, who = worst_photo(errs)
        row.update(worst_photo_deg=round(worst, 4), worst_photo=who,
                   reprojection_px=round(model.compute_mean_reprojection_error(), 4))
    return row


def best_model(recs, rename, gt):
    """The reconstruction holding most of `gt`'s photos (ties: the first)."""
    best, n = None, 0
    for r in recs:
        k = sum(1 for img in r.images.values() if img.has_pose and rename.get(img.name) in gt)
        if k > n:
            best, n = r, k
    return best, n


def matched(method, work, images, threads):
    """The matched database of a pair-file method, made once per permutation (and build)."""
    if method == "exhaustive":
        return nsl.matched_db(work, "exhaustive", None, threads)
    if method == "database":
        return nsl.vop_db(work, "database", images, os.path.join(work, "base.db"), threads)
    if method == "pairs":
        pf = nm.vop_pairs(work, images, threads)
        return nsl.matched_db(work, os.path.basename(pf)[:-4], pf, threads)
    pf = os.path.join(work, f"{method}.{nsl.binary_tag(nsl.VOP)}.txt")
    if not os.path.exists(pf):
        imc.VOP = nsl.VOP
        (imc.vocabtree_pairs if method == "vocabtree" else imc.baseline_pairs)(work, images, pf)
    return nsl.matched_db(work, os.path.basename(pf)[:-4], pf, threads)


def run_cell(method, work, images, gt, rename, seed, threads):
    d, db = nsl.fresh_cell(work, f"gt_{method}", seed)
    t = time.time()
    if method == "reconstruct":
        import vop  # noqa: PLC0415
        res = vop.reconstruct(images, os.path.join(d, "out"), seed=seed, threads=threads,
                              database=os.path.join(work, "base.db"))
        recs, pairs = list(res.reconstructions), res.matched_pairs
    else:
        shutil.copy(matched(method, work, images, threads), db)
        pairs = ce.matched_pair_count(db)
        _, r = ce.mapping(db, images, os.path.join(d, "sparse"), seed=seed, threads=threads)
        recs = list(r.values())
    model, n = best_model(recs, rename, gt)
    row = {"registered": n, "of": len(gt), "pairs": pairs, "seconds": round(time.time() - t, 1),
           "models": sorted((r.num_reg_images() for r in recs), reverse=True)}
    row.update(score(model, rename, gt))
    shutil.rmtree(d, ignore_errors=True)
    return row


def summary(runs):
    """Pooled over a method's runs: AUC means, median-of-medians, the worst photo over all runs."""
    def vals(k):
        return [r[k] for r in runs if k in r]

    out = {"runs": len(runs), "registered": [min(vals("registered")), max(vals("registered"))],
           "pairs_per_photo": round(float(np.mean([r["pairs"] / r["of"] for r in runs])), 2),
           "auc": [round(float(np.mean([r["auc"][i] for r in runs])), 2) for i in range(len(AUC_DEG))]}
    for k in ("median_rot_deg", "median_trans_deg", "reprojection_px"):
        if vals(k):
            out[k] = round(float(np.median(vals(k))), 4)
    if vals("worst_photo_deg"):
        out["worst_photo_deg"] = round(max(vals("worst_photo_deg")), 4)
        out["worst_photo_median_deg"] = round(float(np.median(vals("worst_photo_deg"))), 4)
    return out


def table(results, methods):
    lines = ["| set | method | runs | pairs / photo | registered | AUC@1° / 3° / 5° (mean) | median rotation error (°) | "
             "median translation error (°) | worst photo (°): median run / worst run | reprojection (px) | rotation vs exhaustive |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, res in results.items():
        sums = {m: summary([v for k, v in res.items() if k.split("/")[1].rsplit("_s", 1)[0] == m])
                for m in methods if any(k.split("/")[1].rsplit("_s", 1)[0] == m for k in res)}
        ref = sums.get("exhaustive", {}).get("median_rot_deg")
        for m, s in sums.items():
            lo, hi = s["registered"]
            ratio = f"{s['median_rot_deg'] / ref:.2f}×" if ref and s.get("median_rot_deg") else "–"
            lines.append(f"| {name} | {m} | {s['runs']} | {s['pairs_per_photo']} | {lo}–{hi} | "
                         f"{' / '.join(f'{x:.1f}' for x in s['auc'])} | {s.get('median_rot_deg')} | "
                         f"{s.get('median_trans_deg')} | {s.get('worst_photo_median_deg')} / {s.get('worst_photo_deg')} | "
                         f"{s.get('reprojection_px')} | {ratio} |")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sets", default="strecha_fountain_p11,strecha_herzjesu_p25")
    ap.add_argument("--perms", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--redo", action="store_true", help="rerun runs already in the JSON")
    ap.add_argument("--out", default=OUT)
    a = ap.parse_args()
    methods = [m for m in a.methods.split(",") if m]
    path = a.out + ".json"
    results = json.load(open(path)) if os.path.exists(path) else {}
    tag = nsl.binary_tag(nsl.VOP)
    for name in a.sets.split(","):
        gt = ce.read_gt(os.path.join(DATA, name, "gt_cameras.txt"))
        res = results.setdefault(name, {})
        for p in range(a.perms):
            work, images, _base, mapping = nm.prepare(name, [(name, os.path.join(DATA, name, "images"))], p)
            rename = {k: v[1] for k, v in mapping.items()}
            for m in methods:
                for s in range(a.seeds):
                    key = f"p{p}/{m}_s{s}"
                    build = None if m == "exhaustive" else tag  # exhaustive does not run vop
                    if key in res and not a.redo and res[key].get("build") == build:
                        continue
                    res[key] = run_cell(m, work, images, gt, rename, s, a.threads)
                    res[key]["build"] = build
                    r = res[key]
                    print(f"{name} {key}: {r['registered']}/{r['of']} AUC {r['auc']} median "
                          f"{r.get('median_rot_deg')}° worst {r.get('worst_photo_deg')}°", flush=True)
                    ce.write_json(path, results)
    ce.write_table(a.out + ".md", table(results, methods))


if __name__ == "__main__":
    main()
