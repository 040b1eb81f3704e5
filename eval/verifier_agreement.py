#!/usr/bin/env python3
"""Agreement of the built-in verifier's accept/reject decision (> 10 inliers) with COLMAP's
two-view verification (>= 15 inliers, valid geometry, exhaustive matching) on the candidate pairs
of each set. Needs eval/run.py to have run (it reuses eval/work/<set>/).

Trick: `vop graph --min-inliers 1000000 --no-early-stop` never joins components, so every candidate
pair is verified once; `--save-geometry` records the inlier counts.
"""
import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))
import colmap_eval as ce  # noqa: E402

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
VOP = os.environ.get("VOP_BIN", os.path.join(ROOT, "target", "debug", "vop"))
WORK = os.path.join(ROOT, "eval", "work")

rows = []
for s in sorted(os.listdir(WORK)):
    w = os.path.join(WORK, s)
    cands = os.path.join(w, "cands_builtin_paper-soft.txt")
    if not os.path.exists(cands) or not os.path.exists(os.path.join(w, "exhaustive.db")):
        continue
    geo = os.path.join(w, "all_geometry.txt")
    subprocess.run([VOP, "graph", cands, "--images", os.path.join(w, "images"), "--out", os.path.join(w, "unused.txt"),
                    "--paper", "--min-inliers", "1000000", "--no-early-stop", "--max-rank", "5", "--save-geometry", geo, "-q"], check=True)
    truth = ce.verified_pairs(os.path.join(w, "exhaustive.db"))
    tp = fp = fn = tn = 0
    for line in open(geo):
        if line.startswith("#"):
            continue
        a, b, n = line.split()
        ours = int(n) > 10
        theirs = tuple(sorted((a, b))) in truth
        tp += ours and theirs
        fp += ours and not theirs
        fn += (not ours) and theirs
        tn += (not ours) and not theirs
    total = tp + fp + fn + tn
    rows.append({"set": s, "pairs": total, "both_accept": tp, "vop_only": fp, "colmap_only": fn, "both_reject": tn,
                 "agreement": (tp + tn) / max(total, 1)})
    print(rows[-1], flush=True)
out = os.path.join(ROOT, "docs", "evaluation", "verifier_agreement.json")
json.dump(rows, open(out, "w"), indent=1)
with open(os.path.join(ROOT, "docs", "evaluation", "verifier_agreement.md"), "w") as f:
    f.write("| set | pairs | both accept | vop only | COLMAP only | both reject | agreement |\n|---|---|---|---|---|---|---|\n")
    for r in rows:
        f.write(f"| {r['set']} | {r['pairs']} | {r['both_accept']} | {r['vop_only']} | {r['colmap_only']} | {r['both_reject']} | {100 * r['agreement']:.0f} % |\n")
