#!/usr/bin/env python3
"""vop's own work per photo, in core-seconds, side by side for two builds (issue 34).

    .venv/bin/python -m eval.per_photo_cost --bin before=PATH --bin after=PATH [--sets mixed,opensfm_lund]
                                            [--threads 2] [--repeats 2]

For every folder (the shuffled copies and COLMAP databases of eval/no_scene_lost.py, which must
have run once: eval/work/no_scene_lost/<set>/{images,base.db}) and every build, one after the
other and alternated `--repeats` times, it times

- `vop pairs IMAGES` (defaults: vop extracts its own features, one feature cache-free run),
- `vop pairs IMAGES --colmap-db COPY_OF_BASE.db` (COLMAP's SIFT, 8 192 per photo; vop decodes nothing),
- `vop pairs IMAGES --database NEW.db` (vop's features for the mapper, no COLMAP extraction),
- `vop features IMAGES --feature-cache FRESH` (mode `features`, not in the default list: vop's extraction
  alone, decoding and cache writes included, the side by side of issue 34's item 6; each repeat
  times pycolmap's extraction again right before it, `colmap_sift_alternated`),

each with `--threads T`, and reports wall × T and the process's user + system CPU, per photo (the
fastest run), next to pycolmap's SIFT extraction of the same photos on T threads (timed once).
Results: docs/evaluation/per_photo_cost.json.
"""
import argparse
import json
import os
import resource
import shutil
import subprocess
import time

from eval import common as ce
from eval.common import ROOT

WORK = os.path.join(ROOT, "eval", "work", "no_scene_lost")
MODES = {"pairs": [], "colmap-db": ["--colmap-db"], "database": ["--database"], "features": []}


def timed(cmd):
    """(wall s, user + sys CPU s) of one child process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise RuntimeError(f"{cmd}: {r.stderr}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", action="append", required=True, help="LABEL=PATH of a vop binary")
    ap.add_argument("--sets", default="mixed,opensfm_lund")
    ap.add_argument("--modes", default="pairs,colmap-db,database")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--tmp", default="/tmp/vop-per-photo")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "evaluation", "per_photo_cost.json"))
    a = ap.parse_args()
    bins = [b.split("=", 1) for b in a.bin]
    res = {"threads": a.threads, "bins": dict(bins), "sets": {}}
    for s in a.sets.split(","):
        images = os.path.join(WORK, s, "images")
        n = len(os.listdir(images))
        row = res["sets"].setdefault(s, {"photos": n})
        os.makedirs(a.tmp, exist_ok=True)
        t = time.perf_counter()
        ce.extract(os.path.join(a.tmp, "sift.db"), images, max_features=8192, threads=a.threads)
        row["colmap_sift_core_s_per_photo"] = round((time.perf_counter() - t) * a.threads / n, 3)
        for mode in a.modes.split(","):
            for _ in range(a.repeats):
                if mode == "features":
                    # pycolmap's extraction again beside each repeat: this VM's speed drifts by
                    # up to 1.7× within an hour, so the side by side alternates the two.
                    t = time.perf_counter()
                    ce.extract(os.path.join(a.tmp, "sift.db"), images, max_features=8192, threads=a.threads)
                    sift_now = round((time.perf_counter() - t) * a.threads / n, 3)
                    row.setdefault("colmap_sift_alternated", []).append(sift_now)
                    print(f"{s} pycolmap extraction: {sift_now:.3f} core-s per photo", flush=True)
                for label, path in bins:
                    out = os.path.join(a.tmp, "p.txt")
                    cmd = [path, "-q", "--threads", str(a.threads), "pairs", images, "--out", out]
                    if mode == "features":
                        cache = os.path.join(a.tmp, "features")
                        shutil.rmtree(cache, ignore_errors=True)
                        cmd = [path, "-q", "--threads", str(a.threads), "features", images, "--feature-cache", cache]
                    elif mode == "colmap-db":
                        db = os.path.join(a.tmp, "colmap.db")
                        shutil.copy(os.path.join(WORK, s, "base.db"), db)
                        cmd += ["--colmap-db", db]
                    elif mode == "database":
                        db = os.path.join(a.tmp, "vop.db")
                        if os.path.exists(db):
                            os.remove(db)
                        cmd += ["--database", db]
                    wall, cpu = timed(cmd)
                    cell = row.setdefault(mode, {}).setdefault(label, {"wall_x_threads": [], "cpu": []})
                    cell["wall_x_threads"].append(round(wall * a.threads / n, 3))
                    cell["cpu"].append(round(cpu / n, 3))
                    sift = row["colmap_sift_alternated"][-1] if mode == "features" else row["colmap_sift_core_s_per_photo"]
                    print(f"{s} {mode} {label}: {wall * a.threads / n:.3f} core-s per photo (wall × {a.threads}), "
                          f"{cpu / n:.3f} CPU s per photo, {wall * a.threads / n / sift:.2f}× pycolmap's extraction",
                          flush=True)
        ce.write_json(a.out, res)
    ce.write_json(a.out, res)


if __name__ == "__main__":
    main()
