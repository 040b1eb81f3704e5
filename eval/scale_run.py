#!/usr/bin/env python3
"""`vop pairs` on the generated collection at several sizes (docs/scale.md): cost per photo, memory,
disk, pairs and RANSACs per photo, and the components against the construction's truth.

    .venv/bin/python -m eval.scale_run --vop target/release/vop --sizes 1000,3000,10000 \\
        [--threads 2] [--feature-memory 1024] [--colmap-db] [--out docs/evaluation/scale_run.json]

Each size's collection is made by eval.scale_collection (seed 0) under eval/work/scale/ unless it
is there. One run per size: `/usr/bin/time` gives wall, user + system CPU seconds and the peak
resident set; `-v` logs each stage's time and what was spilled. The truth check: a component (a
scene of the report) mixes scenes when its views come from more than one shared set; a photo
splits when its views lie in more than one component (singletons included).
"""
import argparse
import json
import os
import re
import subprocess
import time
from collections import defaultdict

from eval.common import WORK, write_json
from eval.scale_collection import generate

STAGE = re.compile(r"stage (\S+): (\d+) steps in ([0-9.]+) s")
SPILLED = re.compile(r"features: (\d+) images spilled \((\d+) MiB on disk\)")


def collection(n, seed=0):
    d = os.path.join(WORK, "scale", f"v{n}")
    if not os.path.exists(os.path.join(d, "truth.json")):
        t = time.time()
        generate(n, d, seed)
        print(f"generated {n} views in {time.time() - t:.0f} s", flush=True)
    with open(os.path.join(d, "truth.json")) as f:
        return d, json.load(f)


def du(path):
    total = 0
    for root, _, files in os.walk(path):
        total += sum(os.path.getsize(os.path.join(root, f)) for f in files)
    return total


def truth_check(truth, report):
    views = {v["name"]: v for v in truth["views"]}
    comp = {}
    for k, s in enumerate(report["scenes"]):
        for n in s["images"]:
            comp[n] = k
    for n in report["singletons"]:
        comp[n] = f"single:{n}"
    mixing = [k for k, s in enumerate(report["scenes"])
              if len({views[n]["scene"] for n in s["images"]}) > 1]
    photo_comps = defaultdict(set)
    for n, v in views.items():
        photo_comps[(v["scene"], v["photo"])].add(comp.get(n, f"missing:{n}"))
    split = sorted(f"{s}/{p}" for (s, p), c in photo_comps.items() if len(c) > 1)
    scene_comps = defaultdict(set)
    for n, v in views.items():
        scene_comps[v["scene"]].add(comp.get(n))
    return {
        "components": len(report["scenes"]),
        "singletons": len(report["singletons"]),
        "components_mixing_scenes": len(mixing),
        "photos": len(photo_comps),
        "photos_split": len(split),
        "photos_split_names": split[:20],
        "components_per_scene": {s: len(c) for s, c in sorted(scene_comps.items())},
    }


def colmap_db(d, n, threads):
    """A copy of the views' COLMAP database (pycolmap SIFT, 8 192 features, as the shared sets'),
    extracted once into `d/colmap.db`; returns the copy and the extraction's wall seconds (None
    when it was there)."""
    import shutil

    from eval.common import extract

    db, took = os.path.join(d, "colmap.db"), None
    if not os.path.exists(db):
        took = extract(db + ".part", os.path.join(d, "images"), max_features=8192, threads=threads)
        os.replace(db + ".part", db)
        print(f"extracted {n} views in {took:.0f} s", flush=True)
    run_db = os.path.join(d, "colmap-run.db")
    shutil.copyfile(db, run_db)
    return run_db, took


def run(vop, n, threads, memory, seed=0, tag="run", colmap=False):
    d, truth = collection(n, seed)
    out = os.path.join(d, tag)
    os.makedirs(out, exist_ok=True)
    extra, extraction = [], None
    if colmap:
        db, extraction = colmap_db(d, n, threads)
        extra = ["--colmap-db", db]
    pairs = os.path.join(out, "pairs.txt")
    report = os.path.join(out, "report.json")
    index = os.path.join(out, "index.vopi")
    cmd = ["/usr/bin/time", "-f", "TIME %e %U %S %M", vop, "-v", "--threads", str(threads),
           "--seed", str(seed), "pairs", os.path.join(d, "images"), "--out", pairs,
           "--report", report, "--save-index", index,
           "--save-candidates", os.path.join(out, "candidates.txt"),
           "--save-geometry", os.path.join(out, "geometry.txt")] + extra
    if memory is not None:
        cmd += ["--feature-memory", str(memory)]
    print(" ".join(cmd), flush=True)
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"vop pairs on {n} views failed:\n{r.stderr[-3000:]}")
    wall, user, sys_, rss_kb = r.stderr.strip().splitlines()[-1].split()[1:]
    stages = {}
    for m in STAGE.finditer(r.stderr):
        stages[m.group(1)] = stages.get(m.group(1), 0.0) + float(m.group(3))
    spilled = SPILLED.search(r.stderr)
    with open(report) as f:
        rep = json.load(f)
    with open(pairs) as f:
        npairs = sum(1 for line in f if line.strip())
    st = rep["stats"]
    cpu = float(user) + float(sys_)
    row = {
        "views": n,
        "path": "--colmap-db" if colmap else "vop pairs",
        "colmap_extraction_s": round(extraction, 1) if extraction else None,
        "threads": threads,
        "feature_memory_mib": memory,
        "wall_s": float(wall),
        "cpu_s": round(cpu, 2),
        "cpu_s_per_view": round(cpu / n, 4),
        "wall_s_per_view": round(float(wall) / n, 4),
        "peak_rss_mib": round(int(rss_kb) / 1024, 1),
        "stages_s": {k: round(v, 2) for k, v in stages.items()},
        "index_mib": round(os.path.getsize(index) / 2**20, 1),
        "images_mib": round(du(os.path.join(d, "images")) / 2**20, 1),
        "spilled_views": int(spilled.group(1)) if spilled else 0,
        "spill_mib": int(spilled.group(2)) if spilled else 0,
        "pairs": npairs,
        "pairs_per_view": round(npairs / n, 3),
        "ransacs": st["ransac_runs"],
        "ransacs_per_view": round(st["ransac_runs"] / n, 3),
        "successful": st["successful"],
        "failed": st["failed"],
        "skipped": st["skipped"],
        "truth": truth_check(truth, rep),
    }
    print(json.dumps(row), flush=True)
    return row


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--vop", default="target/release/vop")
    p.add_argument("--sizes", default="1000,3000,10000")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--feature-memory", type=int, default=None,
                   help="MiB (default: vop's own default)")
    p.add_argument("--tag", default="run", help="each size's run folder (beside its images)")
    p.add_argument("--colmap-db", action="store_true",
                   help="the --colmap-db path: pycolmap's SIFT of the views (extracted once, 8 192 "
                        "features, --threads threads) instead of vop's features")
    p.add_argument("--out", default="docs/evaluation/scale_run.json")
    a = p.parse_args()
    # Rows of other sizes or paths already in the file stay.
    old = json.load(open(a.out)) if os.path.exists(a.out) else {}
    rows = old.get("runs", [])
    for n in map(int, a.sizes.split(",")):
        row = {**run(a.vop, n, a.threads, a.feature_memory, tag=a.tag, colmap=a.colmap_db), "vop": a.vop}
        key = (row["views"], row["path"])
        rows = [r for r in rows if (r["views"], r.get("path", "vop pairs")) != key] + [row]
        rows.sort(key=lambda r: (r.get("path", "vop pairs"), r["views"]))
        write_json(a.out, {**old, "runs": rows})


if __name__ == "__main__":
    main()
