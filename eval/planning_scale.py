#!/usr/bin/env python3
"""What planning the sharded builder's rounds costs at 1 000 – 10 000 photos (issue 39, item 3),
measured on the generated collection's in-process runs (eval.scale_run).

    .venv/bin/python -m eval.planning_scale --sizes 1000,3000,10000 [--bin target/release/vop]

For each size it replays the in-process run as the sharded protocol runs it: `vop graph
--verified DIR --plan todo.txt --window W` plans a round, `vop verify --verifier replay --replay
geometry.txt` answers it from the in-process run's recorded geometry (`--save-geometry`), until
the plan is empty. The replay gives every pair the in-process run verified its exact result and
every speculative pair none, which the builder never needs, so the rounds and the final pairs file
are those of a real sharded run with these windows (checked: the pairs file equals the in-process
one), while the verification itself costs nothing here. Planning is timed per call, once reading
the photos' positions every round (`--gps auto`, the only way before `vop positions`) and once
with a positions file read once. Verification's cost is the in-process run's: its RANSAC stage
(2 threads) scaled by pairs verified / RANSACs run. Writes docs/evaluation/planning_scale.json.
"""
import argparse
import json
import os
import shutil
import subprocess
import time

from eval.common import ROOT, WORK, write_json


def run(cmd):
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))}: {r.stderr[-1500:]}")
    return time.perf_counter() - t


def rounds(vop, d, window, positions):
    images, done = os.path.join(d, "images"), os.path.join(d, "run")
    cands, geometry = os.path.join(done, "candidates.txt"), os.path.join(done, "geometry.txt")
    work = os.path.join(d, f"planning_w{window}_{'file' if positions else 'exif'}")
    shutil.rmtree(work, ignore_errors=True)
    ver = os.path.join(work, "verified")
    os.makedirs(ver)
    extra = []
    t_positions = 0.0
    if positions:
        pos = os.path.join(work, "positions.json")
        t_positions = run([*vop, "positions", cands, "--images", images, "--out", pos])
        extra = ["--positions", pos]
    plan, out = os.path.join(work, "todo.txt"), os.path.join(work, "pairs.txt")
    n_rounds = verified = 0
    plan_s = []
    while True:
        plan_s.append(run([*vop, "graph", cands, "--images", images, "--out", out, "--verified", ver,
                           "--plan", plan, "--window", str(window), *extra]))
        todo = sum(1 for _ in open(plan))
        if todo == 0:
            break
        run([*vop, "verify", cands, "--images", images, "--pairs", plan, "--verifier", "replay",
             "--replay", geometry, "--out", os.path.join(ver, f"r{n_rounds}.jsonl")])
        n_rounds += 1
        verified += todo
    same = open(out, "rb").read() == open(os.path.join(done, "pairs.txt"), "rb").read()
    return {"window": window, "positions": "file" if positions else "photos every round",
            "rounds": n_rounds, "verified": verified, "planning_s": round(sum(plan_s), 2),
            "positions_s": round(t_positions, 2), "slowest_round_s": round(max(plan_s), 2),
            "same_pairs": same}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="1000,3000,10000")
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "vop"))
    ap.add_argument("--runs", default="docs/evaluation/scale_run.json",
                    help="eval.scale_run's results (for the RANSAC stage's time)")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "evaluation", "planning_scale.json"))
    a = ap.parse_args()
    vop = [a.bin, "-q", "--seed", "0", "--threads", "2"]
    measured = {r["views"]: r for r in json.load(open(a.runs))["runs"]}
    rows = []
    for n in map(int, a.sizes.split(",")):
        d = os.path.join(WORK, "scale", f"v{n}")
        m = measured[n]
        per_ransac = m["stages_s"]["ransac"] / m["ransacs"]
        for positions in (False, True):
            r = rounds(vop, d, max(256, 2 * n), positions)
            r["views"] = n
            r["in_process_ransacs"] = m["ransacs"]
            r["verification_s_est"] = round(per_ransac * r["verified"], 1)
            r["planning_share"] = round((r["planning_s"] + r["positions_s"]) / r["verification_s_est"], 3)
            print(json.dumps(r), flush=True)
            rows.append(r)
            write_json(a.out, {"command": "python -m eval.planning_scale", "rows": rows})


if __name__ == "__main__":
    main()
