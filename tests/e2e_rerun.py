#!/usr/bin/env python3
"""Reads the rerun recording of `vop pairs --rerun` back with the PyPI rerun-sdk of the same
version (its `rerun rrd verify` / `rrd print` commands) and checks entities and step count."""
import json
import os
import re
import subprocess
import sys
import tempfile
from collections import Counter

VOP = os.environ.get("VOP_BIN", "target/debug/vop")
RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")
IMAGES = "fixtures/sacre_coeur"


def rerun(*args):
    r = subprocess.run([RERUN, *args], capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=120)
    if r.returncode != 0:
        raise SystemExit(f"rerun {' '.join(args)} failed: {r.stderr[-2000:]}")
    return r.stdout


def main():
    subprocess.run([RERUN, "analytics", "disable"], capture_output=True, stdin=subprocess.DEVNULL, timeout=120)
    with tempfile.TemporaryDirectory() as d:
        rrd, report = os.path.join(d, "g.rrd"), os.path.join(d, "r.json")
        subprocess.run([VOP, "pairs", IMAGES, "--out", os.path.join(d, "p.txt"), "--rerun", rrd,
                        "--report", report, "-q"], check=True)
        rerun("rrd", "verify", rrd)
        rows = Counter()
        for line in rerun("rrd", "print", "-v", rrd).splitlines():
            m = re.search(r"with (\d+) rows .* - (/\S+) - data columns", line)
            if m:
                rows[m.group(2)] += int(m.group(1))
        processed = json.load(open(report))["stats"]["processed"]
        for e in ["/graph/nodes", "/graph/accepted", "/stats/components", "/stats/max_component", "/stats/skipped"]:
            assert e in rows, f"missing entity {e}: {sorted(rows)}"
        assert rows["/graph/nodes"] == processed + 1, (rows["/graph/nodes"], processed)
        assert rows["/stats/skipped"] == processed
        n_images = len([f for f in os.listdir(IMAGES) if f.endswith(".jpg")])
        thumbs = [e for e in rows if e.startswith("/images/")]
        assert len(thumbs) == n_images, thumbs
        print(f"e2e_rerun: ok ({processed} steps, {len(rows)} entities)")


if __name__ == "__main__":
    main()
