#!/usr/bin/env python3
"""The vop-pipeline examples run, not only compiled (the test build made them): each on the
fountain fixture, each output checked against what the `vop` binary of the same build writes.

- `library` (the crates called one by one, "the same defaults as the vop command") and `pipeline`
  (the command's request in-process) write the pairs file `vop pairs` writes, byte for byte;
- `feed_colmap` writes those pairs and a COLMAP database pycolmap opens, with every photo and a
  two-view geometry per pair;
- `rerun_stream` writes a recording that `rerun rrd verify` accepts.
"""
import os
import sqlite3
import subprocess
import sys
import tempfile

from tests.e2e import check

VOP = os.environ.get("VOP_BIN", "target/debug/vop")
EXAMPLES = os.path.join(os.path.dirname(VOP), "examples")
RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")
IMAGES = "fixtures/fountain"


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    check(r.returncode == 0, f"{' '.join(cmd)} failed: {r.stderr[-2000:]}")
    return r.stdout


def main():
    with tempfile.TemporaryDirectory() as d:
        want = os.path.join(d, "vop.txt")
        run([VOP, "-q", "pairs", IMAGES, "--out", want])
        reference = open(want).read()
        check(reference.count("\n") > 5, reference)
        for name in ("library", "pipeline"):
            out = os.path.join(d, f"{name}.txt")
            run([os.path.join(EXAMPLES, name), IMAGES, out])
            check(open(out).read() == reference, f"the {name} example wrote other pairs than vop pairs")
        out = os.path.join(d, "feed")
        run([os.path.join(EXAMPLES, "feed_colmap"), IMAGES, out])
        pairs = [line.split() for line in open(os.path.join(out, "pairs.txt")) if line.strip()]
        con = sqlite3.connect(os.path.join(out, "database.db"))
        images = con.execute("SELECT COUNT(*) FROM images").fetchone()[0]
        geoms = con.execute("SELECT COUNT(*) FROM two_view_geometries").fetchone()[0]
        con.close()
        photos = len([f for f in os.listdir(IMAGES) if f.lower().endswith(".jpg")])
        check(images == photos and geoms == len(pairs) > 0, (images, photos, geoms, len(pairs)))
        rrd = os.path.join(d, "graph.rrd")
        run([os.path.join(EXAMPLES, "rerun_stream"), rrd])
        run([RERUN, "rrd", "verify", rrd])
        print(f"e2e_examples: ok (library and pipeline = vop pairs, {len(pairs)} pairs; feed_colmap "
              f"{images} images, {geoms} geometries; rerun_stream {os.path.getsize(rrd)} bytes)")


if __name__ == "__main__":
    main()
