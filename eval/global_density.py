#!/usr/bin/env python3
"""The global mapper (GLOMAP, pycolmap's `global_mapping`) on vop's pairs: how dense must the graph
be for rotation averaging? On the shared sets with ground-truth cameras, mapper seeds 0–4 on 2
threads, the same SIFT (8 192) per set:

- `incremental`: `vop.reconstruct(mapper="incremental")`, vop's default graph (the reference);
- `global`: `vop.reconstruct(mapper="global")`, the same graph;
- `global, extra=3`: the same with three densification edges per photo instead of one
  (`pairs_options={"extra": 3}`);
- `global, exhaustive`: every pair matched, then `global_mapping` (the density ceiling).

    .venv/bin/python -m eval.global_density [--sets strecha_fountain_p11,strecha_herzjesu_p25] [--seeds 0,1,2,3,4]

Per run: registered photos, pairs matched (per photo), median relative-rotation error over all
pairs of registered photos and the worst photo (its median error to the others), degrees against
gt_cameras.txt, and the mean reprojection error. Writes docs/evaluation/global_density.{json,md}.
"""
import os
import shutil
import tempfile
import time

from eval import common as ce
from eval.relax_gt import accuracy, gt_args, gt_sets

MODES = ("incremental", "global", "global, extra=3", "global, exhaustive")


def main():
    a = gt_args("global_density")
    import pycolmap  # noqa: PLC0415
    import vop  # noqa: PLC0415

    seeds = [int(s) for s in a.seeds.split(",")]
    results = {}
    work = tempfile.mkdtemp(prefix="global-density-")
    for name, images, gt, base in gt_sets(a.sets, work, a.threads):
        exhaustive = os.path.join(work, f"{name}-exhaustive.db")
        shutil.copy(base, exhaustive)
        ce.match(exhaustive, None, threads=a.threads)
        for mode in MODES:
            for seed in seeds:
                out = os.path.join(work, f"{name}-{len(results)}-{seed}")
                t = time.time()
                if mode == "global, exhaustive":
                    opts = pycolmap.GlobalPipelineOptions()
                    opts.num_threads, opts.random_seed = a.threads, seed
                    os.makedirs(out)
                    recs = pycolmap.global_mapping(exhaustive, images, out, options=opts)
                    model = max(recs.values(), key=lambda r: r.num_reg_images(), default=None)
                    registered, pairs = (model.num_reg_images() if model else 0), ce.matched_pair_count(exhaustive)
                else:
                    extra = {"extra": 3} if mode.endswith("extra=3") else {}
                    res = vop.reconstruct(images, out, seed=seed, threads=a.threads, database=base,
                                          mapper=mode.split(",")[0], **extra)
                    model, registered, pairs = res.scenes.get(0), res.registered, res.matched_pairs
                row = {"registered": registered, "of": len(gt), "pairs": pairs,
                       "pairs_per_photo": round(pairs / len(gt), 2), "seconds": round(time.time() - t, 1)}
                row.update(accuracy(model, gt))
                results.setdefault(name, {}).setdefault(mode, {})[str(seed)] = row
                print(name, mode, seed, row, flush=True)
                shutil.rmtree(out, ignore_errors=True)
    shutil.rmtree(work, ignore_errors=True)
    ce.write_json(a.out + ".json", results)
    lines = ["| set | mapper, graph | pairs / photo | registered, seeds " + "/".join(map(str, seeds))
             + " | median rotation error (°), per seed | worst photo (°), per seed | reprojection (px) |",
             "|---|---|---|---|---|---|---|"]
    for name, modes in results.items():
        for mode, runs in modes.items():
            rs = list(runs.values())
            lines.append(f"| {name} | {mode} | {rs[0]['pairs_per_photo']} | "
                         + " / ".join(str(r["registered"]) for r in rs) + " | "
                         + " / ".join(str(r.get("median_rot_deg")) for r in rs) + " | "
                         + " / ".join(str(r.get("worst_photo_deg")) for r in rs) + " | "
                         + " / ".join(str(r.get("reprojection_px")) for r in rs) + " |")
    ce.write_table(a.out + ".md", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
