#!/usr/bin/env python3
"""`vop.reconstruct` as a tool on a folder that grows: a set minus 5 photos (a seeded draw), the
same call again (nothing changed), the 5 photos put into the folder and the call again (added
later), and once more (nothing changed).

    .venv/bin/python -m eval.reconstruct_state [--sets opensfm_lund,strecha_herzjesu_p25] [--seed 0]

Per set: wall time of each call (2 threads) and the reruns' ratio to the first call; photos
registered after each call; the pairs the adding call matched and how many of them involve an
added photo; the largest change of an old photo's pose (fixed: 0); models per scene. Writes
docs/evaluation/reconstruct_state.{json,md}.
"""
import argparse
import os
import random
import shutil
import sqlite3
import tempfile
import time

import numpy as np

from eval import common as ce
from eval.common import DATA, ROOT


def pairs_of(db):
    con = sqlite3.connect(db)
    try:
        names = dict(con.execute("SELECT image_id, name FROM images"))
        return {tuple(sorted(names[i] for i in ce.image_ids(pid)))
                for (pid,) in con.execute("SELECT pair_id FROM two_view_geometries")}
    finally:
        con.close()


def poses(res):
    return {img.name: img.cam_from_world().matrix() for m in res.scenes.values() for img in m.images.values()
            if img.has_pose}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sets", default="opensfm_lund,strecha_herzjesu_p25")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "evaluation", "reconstruct_state"))
    a = ap.parse_args()
    import vop  # noqa: PLC0415

    results = {}
    for name in a.sets.split(","):
        src = os.path.join(DATA, name, "images") if os.path.isdir(os.path.join(DATA, name, "images")) else os.path.join(DATA, name)
        photos = sorted(f for f in os.listdir(src) if f.lower().endswith((".jpg", ".jpeg", ".png")))
        later = sorted(random.Random(a.seed).sample(photos, 5))
        work = tempfile.mkdtemp(prefix="vop-state-")
        images, out = os.path.join(work, "images"), os.path.join(work, "out")
        os.makedirs(images)
        for p in photos:
            if p not in later:
                shutil.copy(os.path.join(src, p), images)
        row = {"photos": len(photos), "added_later": later}

        def call(tag):
            t = time.time()
            res = vop.reconstruct(images, out, seed=a.seed, threads=a.threads)
            row[f"{tag}_s"] = round(time.time() - t, 2)
            row[f"{tag}_registered"] = res.registered
            row[f"{tag}_did"] = res.did
            return res

        first = call("first")
        row["first_models"] = {str(k): m.num_reg_images() for k, m in first.scenes.items()}
        call("rerun")
        before_pairs, before_poses = pairs_of(os.path.join(out, "database.db")), poses(first)
        for p in later:
            shutil.copy(os.path.join(src, p), images)
        added = call("add")
        new_pairs = pairs_of(os.path.join(out, "database.db")) - before_pairs
        row["add_pairs"] = len(new_pairs)
        row["add_pairs_involving_added"] = sum(1 for p in new_pairs if set(p) & set(later))
        row["added_registered"] = sum(1 for p in later if any(p in {i.name for i in m.images.values() if i.has_pose}
                                                                  for m in added.scenes.values()))
        after = poses(added)
        row["old_pose_max_change"] = float(max((np.abs(after[n] - before_poses[n]).max() for n in before_poses if n in after),
                                               default=0.0))
        row["add_models"] = {str(k): m.num_reg_images() for k, m in added.scenes.items()}
        call("rerun2")
        row["rerun_ratio"] = round(row["rerun_s"] / row["first_s"], 4)
        row["rerun2_ratio"] = round(row["rerun2_s"] / row["first_s"], 4)
        results[name] = row
        print(name, row, flush=True)
        shutil.rmtree(work, ignore_errors=True)
    ce.write_json(a.out + ".json", results)
    lines = ["| set | first call | rerun (ratio) | photos added later | add call | registered after add | pairs the add matched (involving an added photo) | old poses moved | rerun after add (ratio) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        lines.append(f"| {name} | {r['first_s']} s, {r['first_registered']}/{r['photos'] - 5} | {r['rerun_s']} s ({r['rerun_ratio']}) | "
                     f"{', '.join(r['added_later'])} | {r['add_s']} s | {r['add_registered']}/{r['photos']} ({r['added_registered']} of 5 added) | "
                     f"{r['add_pairs']} ({r['add_pairs_involving_added']}) | {r['old_pose_max_change']:.2e} | {r['rerun2_s']} s ({r['rerun2_ratio']}) |")
    ce.write_table(a.out + ".md", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
