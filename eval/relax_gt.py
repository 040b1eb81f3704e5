#!/usr/bin/env python3
"""Relaxation forced against never, on the shared sets with ground-truth cameras (Strecha
fountain_p11, herzjesu_p25): `vop.reconstruct(relax="always")` against `relax="never"`, same
database (COLMAP SIFT 8 192, extracted once per set), mapper seeds 0–4 on 2 threads (as users run
it: the threaded mapper is random, so each run is reported).

    .venv/bin/python -m eval.relax_gt [--sets strecha_fountain_p11,strecha_herzjesu_p25] [--seeds 0,1,2,3,4]

Per run: photos registered, median relative-rotation error over all pairs of registered photos
(degrees, against gt_cameras.txt), the worst photo (its median error to every other photo), the mean
reprojection error (px), and whether vop's check refused the relaxed model (then the default model
is the result). A third mode, `forced`, keeps the relaxed model whatever the check (`relax.vet`) says and
records the check's verdict (pass, the photos it would leave out, or why it would refuse): the relaxed mapper's own accuracy, which `always` cannot show where the check
refuses (a refused run returns the default model and would pass by skipping). Writes
docs/evaluation/relax_gt.{json,md}.
"""
import argparse
import importlib
import os
import shutil
import tempfile
import time

from eval import common as ce
from eval import gt_accuracy as ga
from eval.common import DATA, ROOT


def per_photo_worst(rec, gt):
    """The largest over photos of each photo's median relative-rotation error to the others."""
    return ga.worst_photo(ga.pair_errors(ga.poses(rec, {}), gt))


def accuracy(model, gt):
    """The row's accuracy fields of ``model`` against ``gt`` (none with fewer than 3 photos): the
    median relative-rotation error, the worst photo and the mean reprojection error."""
    if model is None or model.num_reg_images() < 3:
        return {}
    med, _ = ce.pose_errors(model, gt)
    worst, who = per_photo_worst(model, gt)
    return {"median_rot_deg": round(med, 3), "worst_photo_deg": round(worst, 3), "worst_photo": who,
            "reprojection_px": round(model.compute_mean_reprojection_error(), 3)}


def gt_sets(names, work, threads):
    """(set, images, ground truth, its SIFT database) of each set of `names` (comma-separated),
    the database extracted once (8 192 features) under `work`."""
    for name in names.split(","):
        images = os.path.join(DATA, name, "images")
        base = os.path.join(work, f"{name}.db")
        ce.extract(base, images, max_features=8192, threads=threads)
        yield name, images, ce.read_gt(os.path.join(DATA, name, "gt_cameras.txt")), base


def gt_args(name):
    """The command line both ground-truth scripts take; writes docs/evaluation/<name>.{json,md}."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--sets", default="strecha_fountain_p11,strecha_herzjesu_p25")
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "evaluation", name))
    return ap.parse_args()


def main():
    a = gt_args("relax_gt")
    import vop  # noqa: PLC0415

    relax = importlib.import_module("vop.reconstruct.relax")
    vet = relax.vet
    verdicts: list = []

    def forced(model, reference, evidence, **kw):
        """The relaxed model kept as the mapper made it; what the check would have done, noted."""
        _kept, left, reason = vet(model, reference, evidence, **kw)
        verdicts.append(reason or (f"would leave out {', '.join(left)}" if left else None))
        return model, {}, None

    seeds = [int(s) for s in a.seeds.split(",")]
    results = {}
    work = tempfile.mkdtemp(prefix="relax-gt-")
    for name, images, gt, base in gt_sets(a.sets, work, a.threads):
        for mode in ("never", "always", "forced"):
            for seed in seeds:
                out = os.path.join(work, f"{name}-{mode}-{seed}")
                verdicts.clear()
                relax.vet = forced if mode == "forced" else vet
                t = time.time()
                try:
                    res = vop.reconstruct(images, out, seed=seed, threads=a.threads,
                                          relax="always" if mode == "forced" else mode, database=base)
                finally:
                    relax.vet = vet
                secs = time.time() - t
                model = res.scenes.get(0)
                row = {"registered": res.registered, "of": len(gt), "seconds": round(secs, 1)}
                row.update(accuracy(model, gt))
                sc = res.report["scenes"][0]
                row.update(relaxed=sc["relaxed"], refused=sc["relax_refused"], left_out=sorted(sc.get("left_out") or {}))
                if mode == "forced":
                    row["check_verdicts"] = [v or "pass" for v in verdicts]
                results.setdefault(name, {}).setdefault(mode, {})[str(seed)] = row
                print(name, mode, seed, row, flush=True)
                shutil.rmtree(out, ignore_errors=True)
    shutil.rmtree(work, ignore_errors=True)
    ce.write_json(a.out + ".json", results)
    lines = ["| set | relax | seed | registered | median rotation error (°) | worst photo (°) | reprojection (px) | relaxed model kept |",
             "|---|---|---|---|---|---|---|---|"]
    for name, modes in results.items():
        for mode, runs in modes.items():
            for seed, r in runs.items():
                if mode == "never":
                    kept = "—"
                elif mode == "forced":
                    kept = "kept unchecked; the check said: " + "; ".join(r["check_verdicts"])
                else:
                    kept = ("yes" if r["relaxed"] else f"refused: {r['refused']}") + (
                        f"; left out {', '.join(r['left_out'])}" if r.get("left_out") else "")
                lines.append(f"| {name} | {mode} | {seed} | {r['registered']}/{r['of']} | {r.get('median_rot_deg')} | "
                             f"{r.get('worst_photo_deg')} ({r.get('worst_photo')}) | {r.get('reprojection_px')} | {kept} |")
    ce.write_table(a.out + ".md", "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
