#!/usr/bin/env python3
"""`vop.ray.pairs` on the generated collection, on a local Ray cluster (docs/scale.md, issue 39):
each stage's wall time, the builder's rounds, planning's share of verification, and whether the
pairs file equals the one-process run's (eval.scale_run's, same seed). With `--planner both` the
second run reuses the first's stages (Ray's resume) and runs only the builder rounds again.

    .venv/bin/python -m eval.scale_ray --sizes 1000 [--cpus 2] [--planner both] [--out docs/evaluation/scale_ray.json]

Planning is the driver's `vop.Planner.step` calls (or, with `--planner stateless`, its
`vop graph --verified … --plan` calls, as before the planner), timed one by one; verification is
each round's wall time from its first task's start to its last task's end. A stage's time is the
span of its tasks' start and done markers (the driver's `tasks/` folder).
"""
import argparse
import glob
import json
import os
import shutil
import time

from eval.common import WORK, write_json


def spans(tasks_dir):
    """Task name → (start, end), from the `NAME.PID.started` / `.done` markers."""
    out = {}
    for f in glob.glob(os.path.join(tasks_dir, "*.done")):
        name, pid = os.path.basename(f).split(".")[:2]
        start = float(open(os.path.join(tasks_dir, f"{name}.{pid}.started")).read())
        end = float(open(f).read())
        out[name] = (start, end)
    return out


def stage(sp, prefix):
    picked = [v for k, v in sp.items() if k.startswith(prefix)]
    return round(max(e for _, e in picked) - min(s for s, _ in picked), 2) if picked else None


class Stateless:
    """The planning protocol before `vop.Planner`: one `vop graph --verified … --plan` per round,
    which re-reads every record and replays the builder (the baseline, in the same script)."""

    def __init__(self, candidates, images, output, *, verified, seed, report, **flags):
        self.args = (candidates, images, output)
        self.kw = dict(verified=verified, seed=seed, report=report, **flags)

    def step(self, plan):
        import vop

        r = vop.build_graph(*self.args, plan=plan, **self.kw)
        return r if r is not None else len(vop.read_pairs(plan))


def run(n, cpus, planner, reuse=False, window=None):
    """One `vop.ray.pairs` run; with `reuse`, only the builder rounds run again (the driver skips
    the finished vocabulary, index, feature and retrieval tasks of the run before)."""
    import ray
    import vop
    import vop.ray

    d = os.path.join(WORK, "scale", f"v{n}")
    work = os.path.join(d, "ray")
    if reuse:
        for sub in ("verified", "plans"):
            shutil.rmtree(os.path.join(work, sub), ignore_errors=True)
        for f in glob.glob(os.path.join(work, "tasks", "verify-*")):
            os.remove(f)
    else:
        shutil.rmtree(work, ignore_errors=True)
    plans = []
    inner = vop.ray.Planner
    base = Stateless if planner == "stateless" else inner

    class Timed(base):
        def step(self, plan):
            t = time.perf_counter()
            r = super().step(plan)
            plans.append(time.perf_counter() - t)
            return r

    vop.ray.Planner = Timed
    ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        t = time.perf_counter()
        r = vop.ray.pairs(os.path.join(d, "images"), os.path.join(work, "pairs.txt"), workdir=work, seed=0,
                          window=window)
        total = time.perf_counter() - t
    finally:
        ray.shutdown()
        vop.ray.Planner = inner
    sp = spans(os.path.join(work, "tasks"))
    rounds = sorted({k.split("-")[1] for k in sp if k.startswith("verify-")})
    verification = sum(stage(sp, f"verify-{tag}-") for tag in rounds)
    same = open(os.path.join(work, "pairs.txt"), "rb").read() == open(
        os.path.join(d, "run", "pairs.txt"), "rb").read()
    row = {
        "views": n, "cpus": cpus, "planner": planner, "window": window or max(256, 2 * n), "wall_s": round(total, 1), "wall_s_per_view": round(total / n, 4),
        "stages_reused": reuse,
        "stages_s": {s: stage(sp, p) for s, p in [("vocabulary", "vocab"), ("index and features", ("index-", "features-")),
                                                  ("merge index", "merge-index"), ("retrieve", "retrieve-"),
                                                  ("positions", "positions")]},
        "rounds": len(rounds), "verification_s": round(verification, 1),
        "planning_s": round(sum(plans), 2), "planning_calls": len(plans),
        "planning_share": round(sum(plans) / verification, 3) if verification else None,
        "ransacs": r.stats["ransac_runs"], "same_pairs_as_one_process": same,
    }
    print(json.dumps(row), flush=True)
    return row


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="1000")
    p.add_argument("--cpus", type=int, default=2)
    p.add_argument("--out", default="docs/evaluation/scale_ray.json")
    p.add_argument("--planner", choices=["kept", "stateless", "both"], default="both",
                   help="vop.Planner (kept between rounds), one build_graph per round, or both in turn")
    p.add_argument("--label", default="", help="a name for the build measured (rows with another label stay)")
    p.add_argument("--reuse", action="store_true",
                   help="keep the stages of the last run in the work folder: run the builder rounds only")
    p.add_argument("--windows", default="",
                   help="then the planner again with each of these --window values (rounds only)")
    a = p.parse_args()
    todo = [(k, None) for k in (["stateless", "kept"] if a.planner == "both" else [a.planner])]
    todo += [("kept", int(w)) for w in a.windows.split(",") if w]
    command = f"python -m eval.scale_ray --sizes {a.sizes} --cpus {a.cpus} --planner {a.planner}" + (
        f" --windows {a.windows}" if a.windows else "") + (" --reuse" if a.reuse else "") + (
        f" --label {a.label}" if a.label else "")
    # Rows of other sizes, planners or windows already in the file stay (one invocation per size).
    old = json.load(open(a.out)) if os.path.exists(a.out) else {}
    runs = old.get("runs", [])
    for n in map(int, a.sizes.split(",")):
        for i, (k, w) in enumerate(todo):
            row = {**run(n, a.cpus, k, reuse=i > 0 or a.reuse, window=w), "command": command, "label": a.label}
            key = (n, k, row["window"], a.label)
            runs = [r for r in runs if (r["views"], r.get("planner"), r.get("window", max(256, 2 * r["views"])),
                                        r.get("label", "")) != key]
            runs = sorted(runs + [row], key=lambda r: (r["views"], r.get("planner", ""), r.get("window", 0)))
            write_json(a.out, {**old, "runs": runs})


if __name__ == "__main__":
    main()
