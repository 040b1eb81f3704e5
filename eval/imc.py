#!/usr/bin/env python3
"""Scenes out of a mixed folder, scored the way the Image Matching Challenge 2025 scores them
(issue 37): five ways to pick the pairs, each through the same COLMAP SIFT, matching and mapper,
scored by eval/imc_metric.py (clusterness, mAA of camera centres, their harmonic mean).

    .venv/bin/python -m eval.imc [--folders mixed,outliers] [--seeds 3] [--methods ...]

Folders: `mixed` is eval/no_scene_lost's shuffled 110-photo folder of the six shared sets (its SIFT
database, 8 192 features, is reused); `outliers` is the same plus 10 unrelated photos (scikit-image's
sample photos: astronaut, camera, cat, coffee, coins, Hubble deep field, motorcycle, retina, rocket,
page), whose ground-truth label is `outliers`.

Ground truth (docs/evaluation.md): the Strecha sets' gt_cameras.txt; for the other four a pseudo-ground
truth, as the challenge has: the set matched exhaustively on its own (8 192 features, the largest
setting) and mapped on eval/no_scene_lost's five seeds, the model registering the most photos.
Thresholds: `imc_metric.scaled_thresholds` of each scene.

Methods (pairs → `match_image_pairs`, two-view RANSAC seed 0, once per folder; then the mapper on
2 threads with default options on each seed):
- exhaustive: every pair. On `mixed` the union of the sets' own exhaustive matches (as
  eval/no_scene_lost: matching all 5 995 pairs here takes over an hour), on `outliers` that plus
  every pair with an outlier photo, matched here; its time is estimated at the baseline's matching
  rate per pair (measured in the same folder; the outliers' own pairs are of small photos).
- baseline: the organisers' shortlist, each photo with its 20 nearest by global descriptor (vop's,
  `vop retrieve --method global -k 20`), every pair once.
- vocabtree: COLMAP 3.8's `vocab_tree_retriever` (apt package `colmap`: pycolmap has no tree
  builder and no tree can be downloaded here), 20 images per query, on a tree of 4 096 words built
  from the SIFT of 40 of the folder's own photos (COLMAP's k-means takes ≈ 10 s per photo here;
  a tree from the same collection is optimistic against a generic one).
- vop: `vop pairs IMAGES` defaults; `vop-scenes` is the same run with the clusters taken from its
  `--scenes` labels instead of the mapper's models.
- vop-database: `vop pairs --database`: vop's own features and verified matches, no COLMAP matching.
- reconstruct: `vop.reconstruct(IMAGES, OUT, seed=S, database=copy of base.db)`: vop's pairs, the
  mapper per component from vop's initial pair, then the closed loop (eval/no_scene_lost's method);
  run whole per seed, its time includes matching and mapping.

A mapper model is a cluster; a photo no model registers is an outlier. Results:
docs/evaluation/imc.json (every run; runs already there are kept) and imc.md (the table).
"""
import argparse
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import time

import numpy as np

from eval import common as ce
from eval import imc_metric as im
from eval.common import DATA, ROOT
from eval.no_scene_lost import SETS, merged_exhaustive

VOP = os.environ.get("VOP_BIN", os.path.join(ROOT, "target", "release", "vop"))
NSL = os.path.join(ROOT, "eval", "work", "no_scene_lost")
WORK = os.path.join(ROOT, "eval", "work", "imc")
OUT = os.path.join(ROOT, "docs", "evaluation", "imc")
OUTLIER_PHOTOS = ["astronaut.png", "camera.png", "chelsea.png", "coffee.png", "coins.png",
                  "hubble_deep_field.jpg", "motorcycle_left.png", "retina.jpg", "rocket.jpg", "page.png"]
METHODS = ["exhaustive", "baseline", "vocabtree", "vop", "vop-database", "reconstruct"]
STRECHA = {"strecha_fountain_p11", "strecha_herzjesu_p25"}


def reference_centres(label):
    """{original name: camera centre} of a set's ground truth or pseudo-ground truth, and which."""
    if label in STRECHA:
        gt = ce.read_gt(os.path.join(DATA, label, "gt_cameras.txt"))
        return {n: -r.T @ t for n, (r, t) in gt.items()}, "gt_cameras.txt"
    import pycolmap
    work = os.path.join(NSL, label)
    set_map = json.load(open(os.path.join(work, "mapping.json")))
    best, where = {}, None
    for s in range(5):
        sparse = os.path.join(work, f"exhaustive_s{s}", "sparse")
        for m in sorted(os.listdir(sparse)) if os.path.isdir(sparse) else []:
            c = im.centres_of(pycolmap.Reconstruction(os.path.join(sparse, m)))
            if len(c) > len(best):
                best, where = c, f"exhaustive seed {s} model {m}"
    if not best:
        sys.exit(f"{label}: no exhaustive model under {work}: run `python -m eval.no_scene_lost --sets {label} "
                 f"--methods exhaustive` first")
    return {set_map[n][1]: c for n, c in best.items()}, f"pseudo: {where}, {len(best)}/{len(set_map)}"


def ground_truth(mapping):
    """{image: (scene, centre or None)}, thresholds per scene, and where each reference came from."""
    refs = {s: reference_centres(s) for s in sorted({v[0] for v in mapping.values() if v[0] != im.OUTLIERS})}
    gt = {n: (s, refs[s][0].get(f) if s in refs else None) for n, (s, f) in mapping.items()}
    th = {s: im.scaled_thresholds(list(r[0].values())).tolist() for s, r in refs.items()}
    return gt, th, {s: r[1] for s, r in refs.items()}


def prepare(folder):
    """(work, images, base.db, exhaustive.db or None, mapping) of a folder."""
    mixed = os.path.join(NSL, "mixed")
    if folder == "mixed":
        exh = os.path.join(mixed, "exhaustive.db")
        mapping = json.load(open(os.path.join(mixed, "mapping.json")))
        if not os.path.exists(exh):
            merged_exhaustive(mixed, mapping, NSL)
        return mixed, os.path.join(mixed, "images"), os.path.join(mixed, "base.db"), exh, mapping
    work = os.path.join(WORK, folder)
    images = os.path.join(work, "images")
    base = os.path.join(work, "base.db")
    mapping_file = os.path.join(work, "mapping.json")
    if not os.path.exists(mapping_file):
        from PIL import Image
        import skimage
        shutil.rmtree(work, ignore_errors=True)
        shutil.copytree(os.path.join(mixed, "images"), images)
        mapping = json.load(open(os.path.join(mixed, "mapping.json")))
        new = []
        for k, f in enumerate(OUTLIER_PHOTOS):
            name = f"img_{len(mapping) + k:04d}.jpg"
            Image.open(os.path.join(os.path.dirname(skimage.__file__), "data", f)).convert("RGB").save(
                os.path.join(images, name), quality=95)
            mapping[name] = [im.OUTLIERS, f]
            new.append(name)
        for db in ("base.db", "exhaustive.db"):
            shutil.copy(os.path.join(mixed, db), os.path.join(work, db + ".tmp"))
            opts = ce.pycolmap.FeatureExtractionOptions()
            opts.num_threads = 2
            opts.sift.max_num_features = 8192
            ce.pycolmap.extract_features(os.path.join(work, db + ".tmp"), images, image_names=new,
                                         extraction_options=opts, device=ce.pycolmap.Device.cpu)
        # Exhaustive: the mixed folder's matches plus every pair with a new photo.
        pf = os.path.join(work, "exhaustive_new_pairs.txt")
        old = sorted(n for n in mapping if n not in new)
        with open(pf, "w") as f:
            for i, a in enumerate(new):
                for b in old + new[i + 1:]:
                    f.write(f"{a} {b}\n")
        t = ce.match(os.path.join(work, "exhaustive.db.tmp"), pf)
        n_new = len(new) * len(old) + len(new) * (len(new) - 1) // 2
        ce.write_json(os.path.join(work, "exhaustive_rate.json"), {"pairs": n_new, "seconds": t})
        for db in ("base.db", "exhaustive.db"):
            os.replace(os.path.join(work, db + ".tmp"), os.path.join(work, db))
        ce.write_json(mapping_file, mapping)
    mapping = json.load(open(mapping_file))
    return work, images, base, os.path.join(work, "exhaustive.db"), mapping


def run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))}: {r.stderr[-2000:]}")
    return r.stdout


def write_pairs(path, pairs):
    pairs = sorted({tuple(sorted(p)) for p in pairs if p[0] != p[1]})
    with open(path + ".tmp", "w") as f:
        f.writelines(f"{a} {b}\n" for a, b in pairs)
    os.replace(path + ".tmp", path)
    return len(pairs)


def baseline_pairs(work, images, out):
    idx, cands = os.path.join(work, "baseline.vopi"), os.path.join(work, "baseline_candidates.txt")
    run([VOP, "-q", "--seed", "0", "--threads", "2", "index", images, "--out", idx])
    run([VOP, "-q", "--seed", "0", "--threads", "2", "retrieve", idx, "--method", "global", "-k", "20",
         "--out", cands])
    pairs = [line.split()[:2] for line in open(cands) if line.strip() and not line.startswith("#")]
    return write_pairs(out, pairs)


def vocabtree_pairs(work, images, out, num_images=20):
    env = dict(os.environ, QT_QPA_PLATFORM="offscreen")
    db, tree = os.path.join(work, "vt38.db"), os.path.join(work, "vt38_tree.bin")
    for p in (db, tree):
        if os.path.exists(p):
            os.remove(p)
    run(["colmap", "feature_extractor", "--database_path", db, "--image_path", images,
         "--SiftExtraction.use_gpu", "0", "--SiftExtraction.num_threads", "2",
         "--SiftExtraction.max_num_features", "8192"], env=env)
    # At most 40 photos train the tree (COLMAP refuses more than the database holds).
    con = sqlite3.connect(db)
    n = con.execute("SELECT COUNT(*) FROM images").fetchone()[0]
    con.close()
    run(["colmap", "vocab_tree_builder", "--database_path", db, "--vocab_tree_path", tree,
         "--num_visual_words", "4096", "--max_num_images", str(min(40, n))], env=env)
    text = run(["colmap", "vocab_tree_retriever", "--database_path", db, "--vocab_tree_path", tree,
                "--num_images", str(num_images + 1)], env=env)
    pairs, query = [], None
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("Querying for image"):
            query = line.split()[3]
        elif "image_name=" in line and query:
            pairs.append((query, line.split("image_name=")[1].split(",")[0].strip()))
    if not pairs:
        raise RuntimeError(f"vocab_tree_retriever printed no pairs: {text[:500]}")
    return write_pairs(out, pairs)


def select(method, work, images, base, exh):
    """The matched database of a method and what it cost: (db, pairs, selection_s, matching_s)."""
    db = os.path.join(work, f"imc_{method}.db")
    meta = db + ".json"
    if os.path.exists(meta):
        return db, json.load(open(meta))
    info = {}
    if method == "exhaustive":
        n = len(os.listdir(images))
        rate_file = os.path.join(WORK, "outliers", "exhaustive_rate.json")
        if not os.path.exists(rate_file):
            prepare("outliers")  # matches the outliers' pairs, which measures the rate
        rate = json.load(open(rate_file))
        info = {"pairs": n * (n - 1) // 2, "selection_s": 0.0,
                "matching_s": round(rate["seconds"] / rate["pairs"] * n * (n - 1) / 2, 1),
                "matching_estimated": True}
        shutil.copy(exh, db)
    elif method == "vop-database":
        t = time.time()
        tmp = db + ".tmp"
        if os.path.exists(tmp):
            os.remove(tmp)
        run([VOP, "-q", "--seed", "0", "--threads", "2", "pairs", images, "--out",
             os.path.join(work, "imc_vopdb_pairs.txt"), "--database", tmp])
        info = {"selection_s": round(time.time() - t, 1), "matching_s": 0.0,
                "pairs": ce.matched_pair_count(tmp)}
        os.replace(tmp, db)
    else:
        pf = os.path.join(work, f"imc_{method}_pairs.txt")
        t = time.time()
        if method == "baseline":
            n = baseline_pairs(work, images, pf)
        elif method == "vocabtree":
            n = vocabtree_pairs(work, images, pf)
        else:  # vop
            run([VOP, "-q", "--seed", "0", "--threads", "2", "pairs", images, "--out", pf,
                 "--scenes", os.path.join(work, "imc_vop_scenes.csv")])
            n = sum(1 for _ in open(pf))
        sel = time.time() - t
        shutil.copy(base, db + ".tmp")
        info = {"pairs": n, "selection_s": round(sel, 1),
                "matching_s": round(ce.match(db + ".tmp", pf), 1)}
        os.replace(db + ".tmp", db)
    ce.write_json(meta, info)
    return db, info


def vop_scene_labels(work):
    import csv
    with open(os.path.join(work, "imc_vop_scenes.csv")) as f:
        return {r["image"]: r["scene"] or im.OUTLIERS for r in csv.DictReader(f)}


def evaluate(recs, gt, th, labels=None):
    models = [im.centres_of(r) for r in recs.values()]
    sub = im.submission_from_models(list(gt), models)
    if labels is not None:  # clusters from vop's labels, poses from the models
        sub = {n: (labels.get(n, im.OUTLIERS), c) for n, (_, c) in sub.items()}
    r = im.score_dataset(gt, sub, th)
    return {"score": r["score"], "mAA": r["mAA"], "clusterness": r["clusterness"],
            "models": sorted((len(m) for m in models), reverse=True)}


def run_reconstruct(res, work, images, base, gt, th, seeds, folder, path, results):
    import vop
    for s in seeds:
        key = f"reconstruct_s{s}"
        if key in res:
            continue
        d = os.path.join(work, f"imc_reconstruct_s{s}")
        shutil.rmtree(d, ignore_errors=True)
        os.makedirs(d)
        db = os.path.join(d, "database.db")
        shutil.copy(base, db)
        t = time.time()
        r = vop.reconstruct(images, os.path.join(d, "out"), seed=s, threads=2, database=db)
        total = time.time() - t
        recs = dict(enumerate(r.reconstructions))
        res[key] = dict(evaluate(recs, gt, th), mapping_s=round(total, 1), pairs=r.matched_pairs)
        os.remove(db)
        print(f"{folder} {key}: score {res[key]['score']:.3f} (mAA {res[key]['mAA']:.3f}, clusterness "
              f"{res[key]['clusterness']:.3f}) models {res[key]['models'][:8]}", flush=True)
        ce.write_json(path, results)
    runs = [res[f"reconstruct_s{s}"] for s in seeds]
    res["_reconstruct"] = {"pairs": round(float(np.mean([r["pairs"] for r in runs]))), "selection_s": 0.0,
                           "matching_s": 0.0, "whole_run": True}


def table(results, seeds):
    lines = ["| folder | method | pairs | pairs / photo | time (s) | clusterness | mAA | score, seed " +
             " / ".join(map(str, seeds)) + " | mean score |", "|---|---|---|---|---|---|---|---|---|"]
    for folder, res in results.items():
        for method in METHODS + ["vop-scenes"]:
            runs = [res.get(f"{method}_s{s}") for s in seeds]
            if not any(runs):
                continue
            info = res[f"_{'vop' if method == 'vop-scenes' else method}"]
            mapping_s = np.mean([r["mapping_s"] for r in runs if r])
            matching_s = info["matching_s"] or 0
            if info.get("matching_estimated") and "_baseline" in res:
                # The baseline's pairs are a spread of the folder's photos: its matching rate.
                b = res["_baseline"]
                matching_s = info["pairs"] * b["matching_s"] / b["pairs"]
            total = (info["selection_s"] or 0) + matching_s + mapping_s
            est = " (est.)" if info.get("matching_estimated") else ""
            if info.get("whole_run"):
                est = " (whole run)"
            f3 = lambda k: " / ".join(f"{r[k]:.3f}" if r else "–" for r in runs)  # noqa: E731
            mean = np.mean([r["score"] for r in runs if r])
            lines.append(f"| {folder} ({res['_images']}) | {method} | {info['pairs']} | "
                         f"{info['pairs'] / res['_images']:.2f} | {total:.0f}{est} | {f3('clusterness')} | "
                         f"{f3('mAA')} | {f3('score')} | {mean:.3f} |")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--folders", default="mixed,outliers")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--methods", default=",".join(METHODS))
    ap.add_argument("--out", default=OUT)
    a = ap.parse_args()
    path = a.out + ".json"
    results = json.load(open(path)) if os.path.exists(path) else {}
    seeds = list(range(a.seeds))
    for folder in a.folders.split(","):
        work, images, base, exh, mapping = prepare(folder)
        gt, th, sources = ground_truth(mapping)
        res = results.setdefault(folder, {})
        res.update({"_images": len(mapping), "_reference": sources, "_thresholds": th})
        for method in a.methods.split(","):
            if method == "reconstruct":
                run_reconstruct(res, work, images, base, gt, th, seeds, folder, path, results)
                continue
            db, info = select(method, work, images, base, exh)
            res[f"_{method}"] = info
            for s in seeds:
                key = f"{method}_s{s}"
                if key not in res:
                    run_db = os.path.join(work, f"imc_run_{method}_s{s}.db")
                    shutil.copy(db, run_db)
                    st, recs = ce.mapping(run_db, images, os.path.join(work, f"imc_{method}_s{s}"), seed=s, threads=2)
                    res[key] = dict(evaluate(recs, gt, th), mapping_s=round(st["mapping_s"], 1))
                    if method == "vop":
                        res[f"vop-scenes_s{s}"] = dict(evaluate(recs, gt, th, vop_scene_labels(work)),
                                                       mapping_s=res[key]["mapping_s"])
                    os.remove(run_db)
                    r = res[key]
                    print(f"{folder} {key}: score {r['score']:.3f} (mAA {r['mAA']:.3f}, clusterness "
                          f"{r['clusterness']:.3f}) models {r['models'][:8]}", flush=True)
                    ce.write_json(path, results)
    ce.write_table(a.out + ".md", table(results, seeds))


if __name__ == "__main__":
    main()
