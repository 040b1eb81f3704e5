#!/usr/bin/env python3
"""No scene lost: exhaustive matching, vop's plain pairs file and `vop.reconstruct`, side by side on
the same mapper seeds, on every shared set and the mixed folder (issue 33).

    .venv/bin/python -m eval.no_scene_lost [--sets a,b|all] [--mixed] [--seeds 5]
                                            [--methods exhaustive,pairs,colmap-db,database,reconstruct]
                                            [--threads 2]

Protocol (docs/evaluation.md, "No scene lost"): every set is copied with shuffled names (seed 1234,
as eval/run.py), COLMAP SIFT is extracted once (8 192 features, 2 threads) into `base.db`; each
method starts from a copy of it. Two-view RANSAC is seeded with the mapper seed; the mapper runs on
2 threads with default options, as users run it (not reproducible run to run: each seed is one run).

- exhaustive: `match_exhaustive`, then `incremental_mapping` (defaults).
- pairs: `vop pairs IMAGES --seed 0` (defaults), `match_image_pairs` of that file, then the mapper
  with COLMAP's defaults: what a `vop pairs` + `colmap matches_importer` + `colmap mapper` user gets.
- colmap-db: `vop pairs IMAGES --seed 0 --colmap-db COPY` on a copy of base.db: vop decides on
  COLMAP's own SIFT and writes the verified geometries itself (no COLMAP matching), then the mapper
  with COLMAP's defaults: pipeline (d) of docs/benchmarks.md.
- database: `vop pairs IMAGES --seed 0 --database NEW`: vop's own features and matches in a new
  database (base.db unused), then the mapper with COLMAP's defaults: pipeline (e).
- reconstruct: `vop.reconstruct(IMAGES, OUT, seed=S, database=copy of base.db)`: vop's pairs, the
  mapper per component from vop's initial pair, then the closed loop.

Registered = the sum over scenes of the most photos of that scene in one model (for one set: its
largest model; a photo in a second model counts as lost); `registered_any_model` counts every model. Results: docs/evaluation/no_scene_lost.json
(every run) and no_scene_lost.md (the table). Runs already in the JSON are kept (resume).
"""
import argparse
import functools
import hashlib
import json
import os
import shutil
import subprocess
import time

from eval import common as ce
from eval.run import shuffled_copy
from eval.common import ROOT

VOP = os.environ.get("VOP_BIN", os.path.join(ROOT, "target", "debug", "vop"))
WORK = os.path.join(ROOT, "eval", "work", "no_scene_lost")
OUT = os.path.join(ROOT, "docs", "evaluation")
SETS = ["hloc_sacre_coeur", "strecha_fountain_p11", "strecha_herzjesu_p25", "opensfm_lund",
        "drone_brighton", "drone_palm_desert"]


def prepare(label, src_dirs):
    """Shuffled copy + one SIFT extraction; returns (work, images, base_db, scene_of)."""
    work = os.path.join(WORK, label)
    images = os.path.join(work, "images")
    base = os.path.join(work, "base.db")
    mapping_file = os.path.join(work, "mapping.json")
    if not (os.path.exists(base) and os.path.exists(mapping_file)):
        os.makedirs(work, exist_ok=True)
        mapping = shuffled_copy(src_dirs, images, seed=1234)
        ce.write_json(mapping_file, mapping)
        t = time.time()
        ce.extract(base + ".tmp", images, max_features=8192)
        os.replace(base + ".tmp", base)
        print(f"{label}: extracted in {time.time() - t:.0f} s", flush=True)
    mapping = json.load(open(mapping_file))
    return work, images, base, {k: v[0] for k, v in mapping.items()}


def summarize(recs, scene_of, seconds, pairs, n_images, extra=None):
    models = sorted((sorted(img.name for img in r.images.values() if img.has_pose) for r in recs.values()),
                    key=len, reverse=True)
    per_scene = {}
    for m in models:
        for s in {scene_of[i] for i in m}:
            per_scene[s] = max(per_scene.get(s, 0), sum(1 for i in m if scene_of[i] == s))
    row = {"registered": sum(per_scene.values()), "registered_any_model": len({i for m in models for i in m}),
           "models": [len(m) for m in models],
           "per_scene": per_scene, "mixed_models": sum(len({scene_of[i] for i in m}) > 1 for m in models),
           "pairs": pairs, "pairs_per_image": round(pairs / n_images, 3), "seconds": round(seconds, 1)}
    row.update(extra or {})
    return row


def merged_exhaustive(work, mapping, data_work):
    """The mixed folder's exhaustive matches as the union of every set's own exhaustive matches
    (the same SIFT: COLMAP's extraction is deterministic, checked per image by keypoint count).
    Cross-scene pairs are not matched: in every earlier full exhaustive run of the mixed folder no
    model mixed scenes (docs/evaluation.md), and matching the 5 995 pairs takes over an hour here."""
    pycolmap = ce.pycolmap
    out = os.path.join(work, "exhaustive.db")
    shutil.copy(os.path.join(work, "base.db"), out + ".tmp")
    mixed = pycolmap.Database.open(out + ".tmp")
    mid = {img.name: img.image_id for img in mixed.read_all_images()}
    by_origin = {(s, f): name for name, (s, f) in mapping.items()}
    for label in sorted({s for s, _ in mapping.values()}):
        set_work = os.path.join(data_work, label)
        set_map = json.load(open(os.path.join(set_work, "mapping.json")))
        db = pycolmap.Database.open(os.path.join(set_work, "exhaustive.db"))
        sid = {img.image_id: img.name for img in db.read_all_images()}
        to_mixed = {i: mid[by_origin[tuple(set_map[n])]] for i, n in sid.items()}
        for i, m in to_mixed.items():
            assert db.num_keypoints_for_image(i) == mixed.num_keypoints_for_image(m), (label, sid[i])
        pair_ids, geoms = db.read_two_view_geometries()
        for pid, g in zip(pair_ids, geoms):
            a, b = ce.image_ids(pid)
            mixed.write_matches(to_mixed[a], to_mixed[b], db.read_matches(a, b))
            mixed.write_two_view_geometry(to_mixed[a], to_mixed[b], g)
        db.close()
    mixed.close()
    os.replace(out + ".tmp", out)


def matched_db(work, name, pairs_file, threads):
    """`work/name.db`: base.db with `pairs_file` (None: all pairs) matched, RANSAC seed 0; made once."""
    out = os.path.join(work, f"{name}.db")
    if not os.path.exists(out):
        shutil.copy(os.path.join(work, "base.db"), out + ".tmp")
        ce.match(out + ".tmp", pairs_file, threads=threads)
        os.replace(out + ".tmp", out)
    return out


@functools.lru_cache(maxsize=None)
def binary_tag(path):
    """A short tag of the vop binary at `path` (its bytes' hash), so that a database one build
    wrote is never read back as another's; hashed once per run, not per set and seed."""
    h = hashlib.sha1()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:10]


def vop_db(work, method, images, base, threads):
    """`work/method.<binary tag>.db`: the database `vop pairs` writes for a DB_METHODS method (seed
    0); made once per build and shared by the mapper seeds, as the exhaustive and plain-pairs
    matches are."""
    out = os.path.join(work, f"{method}.{binary_tag(VOP)}.db")
    if not os.path.exists(out):
        flag, from_base = DB_METHODS[method]
        tmp = out + ".tmp"
        if os.path.exists(tmp):
            os.remove(tmp)
        if from_base:
            shutil.copy(base, tmp)
        r = subprocess.run([VOP, "-q", "--seed", "0", "--threads", str(threads), "pairs", images,
                            "--out", os.path.join(work, f"{method}.txt"), flag, tmp], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(r.stderr)
        os.replace(tmp, out)
    return out


VARIANTS = {"pairs": []}
# Methods whose vop run writes the database the mapper reads: the flag that names it, and whether it
# starts from a copy of base.db (COLMAP's SIFT) or from nothing (vop's own features).
DB_METHODS = {"colmap-db": ("--colmap-db", True), "database": ("--database", False)}
# Another vop binary for a plain-pairs variant (`--bin LABEL=PATH`: method pairs-LABEL), to put
# two builds side by side on the same extraction and seeds.
BINS = {}


def fresh_cell(work, method, seed):
    """An empty folder for one (method, mapper seed) run and its database's path there."""
    d = os.path.join(work, f"{method}_s{seed}")
    shutil.rmtree(d, ignore_errors=True)
    os.makedirs(d)
    return d, os.path.join(d, "database.db")


def run_method(method, work, images, base, scene_of, seed, threads, mapping=None):
    """One mapper seed of one method. Exhaustive and plain-pairs matching is done once per set (two-view
    RANSAC seed 0) and shared by the mapper seeds; `vop.reconstruct` runs whole per seed."""
    n = len(scene_of)
    d, db = fresh_cell(work, method, seed)
    t = time.time()
    if method == "reconstruct":
        import vop
        shutil.copy(base, db)
        res = vop.reconstruct(images, os.path.join(d, "out"), seed=seed, threads=threads, database=db)
        return summarize({i: r for i, r in enumerate(res.reconstructions)}, scene_of, time.time() - t,
                         res.matched_pairs, n, {"rounds": [{k: v for k, v in r.items() if k != "pairs"} for r in res.rounds]})
    if method == "exhaustive":
        if os.path.basename(work) == "mixed" and not os.path.exists(os.path.join(work, "exhaustive.db")):
            merged_exhaustive(work, mapping, os.path.dirname(work))
        src = matched_db(work, "exhaustive", None, threads)
    elif method in DB_METHODS:
        src = vop_db(work, method, images, base, threads)
    else:
        # Keyed by the build, like vop_db's databases: another VOP_BIN or --bin gets its own.
        tagged = f"{method}.{binary_tag(BINS.get(method, VOP))}"
        pf = os.path.join(work, f"{tagged}.txt")
        if not os.path.exists(pf):
            r = subprocess.run([BINS.get(method, VOP), "-q", "--seed", "0", "--threads", str(threads), "pairs", images, "--out", pf + ".tmp",
                                *VARIANTS[method]], capture_output=True, text=True)
            if r.returncode != 0:
                raise RuntimeError(r.stderr)
            os.replace(pf + ".tmp", pf)
        src = matched_db(work, tagged, pf, threads)
    shutil.copy(src, db)
    pairs = ce.matched_pair_count(db)
    _, recs = ce.mapping(db, images, os.path.join(d, "sparse"), seed=seed, threads=threads)
    return summarize(recs, scene_of, time.time() - t, pairs, n)


def table(results, seeds):
    lines = ["| set | method | pairs / photo | registered, mapper seed " + " / ".join(map(str, seeds)) + " | per scene (mixed) |",
             "|---|---|---|---|---|"]
    for label in sorted(results, key=lambda s: (s == "mixed", s)):
        found = {k.rsplit("_s", 1)[0] for k in results[label] if not k.startswith("_")}
        for method in sorted(found, key=lambda m: (m != "exhaustive", m == "reconstruct", m)):
            rows = [results[label].get(f"{method}_s{s}") for s in seeds]
            if not any(rows):
                continue
            ppi = sorted({r["pairs_per_image"] for r in rows if r})
            if method == "exhaustive":  # every pair, whatever the merged mixed database holds
                ppi = [(results[label]["_images"] - 1) / 2]
            ppi_s = f"{ppi[0]:.2f}" if len(ppi) == 1 else f"{ppi[0]:.2f}–{ppi[-1]:.2f}"
            cells = " / ".join(str(r["registered"]) if r else "–" for r in rows)
            scenes = ""
            if label == "mixed":
                short = {s: s.split("_", 1)[1] for s in SETS}
                per = [", ".join(f"{short[k]} {r['per_scene'].get(k, 0)}" for k in SETS) for r in rows if r]
                scenes = f"{per[0]} (every seed)" if len(set(per)) == 1 else "; ".join(f"s{i}: {p}" for i, p in enumerate(per))
            lines.append(f"| {label} ({results[label]['_images']}) | {method} | {ppi_s} | {cells} | {scenes} |")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "data"))
    ap.add_argument("--sets", default="all")
    ap.add_argument("--mixed", action="store_true")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--methods", default="exhaustive,pairs,reconstruct")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--redo", action="store_true", help="rerun runs already in the JSON")
    ap.add_argument("--out", default=os.path.join(OUT, "no_scene_lost"))
    ap.add_argument("--variant", action="append", default=[],
                    help="a plain-pairs variant LABEL=FLAGS (vop pairs flags), run as method pairs-LABEL")
    ap.add_argument("--bin", action="append", default=[],
                    help="a plain-pairs variant LABEL=PATH: another vop binary, run as method pairs-LABEL")
    a = ap.parse_args()
    for v in a.bin:
        label, path = v.split("=", 1)
        VARIANTS[f"pairs-{label}"] = []
        BINS[f"pairs-{label}"] = os.path.abspath(path)
    for v in a.variant:
        label, flags = v.split("=", 1)
        VARIANTS[f"pairs-{label}"] = flags.split()
    sets = SETS if a.sets == "all" else [s for s in a.sets.split(",") if s]
    labels = [(s, [(s, os.path.join(a.data, s, "images"))]) for s in sets]
    if a.mixed:
        labels.append(("mixed", [(s, os.path.join(a.data, s, "images")) for s in SETS]))
    path = a.out + ".json"
    results = json.load(open(path)) if os.path.exists(path) else {}
    seeds = list(range(a.seeds))
    for label, src in labels:
        work, images, base, scene_of = prepare(label, src)
        mapping = json.load(open(os.path.join(work, "mapping.json")))
        res = results.setdefault(label, {})
        res["_images"] = len(scene_of)
        for method in [m for m in a.methods.split(",") if m]:
            for s in seeds:
                key = f"{method}_s{s}"
                if key in res and not a.redo:
                    continue
                res[key] = run_method(method, work, images, base, scene_of, s, a.threads, mapping)
                r = res[key]
                print(f"{label} {key}: {r['registered']} registered {r['models']}, {r['pairs']} pairs, {r['seconds']} s",
                      flush=True)
                ce.write_json(path, results)
    ce.write_table(a.out + ".md", table(results, seeds))


if __name__ == "__main__":
    main()
