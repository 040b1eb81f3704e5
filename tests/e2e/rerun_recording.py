#!/usr/bin/env python3
"""Reads the rerun recordings of `vop pairs --rerun` back with the PyPI rerun-sdk of the same version
(`rerun rrd verify`, and its RRD reader for the data) and checks them against the run's report:

- the blueprint is in the file: one blueprint store with a viewport and the five views (graph,
  current edge, outcome, candidate bars, time series);
- every processed edge has its outcome text, naming its pair and saying what the report says;
- every heat map is a 16 × 16 image, and the pair view exists exactly for the edges that ran RANSAC;
- the inlier lines of each verified edge are as many as the report's inliers, drawn inside the
  two photos;
- the final graph's nodes, grouped by colour, are the report's components, and each edge state
  (tree, densification, initial pair, failed) has as many lines as the report has such edges;
- the levels: `summary` holds no photos and is the smallest, `full` has the pair view at every step
  and is the largest (sizes printed: docs/viewer.md quotes them);
- live streaming (`--rerun-connect`) to a gRPC server on localhost delivers every step.
"""
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from collections import Counter

from rerun.experimental import RrdReader
from tests.e2e import check

VOP = os.environ.get("VOP_BIN", "target/debug/vop")
RERUN = os.path.join(os.path.dirname(sys.executable), "rerun")
IMAGES = "fixtures/sacre_coeur"
WORD = {"accepted": "verified", "skipped": "skipped", "failed": "failed", "repeated": "repeated",
        "bridge-rejected": "bridge rule", "gave-up": "gave up", "error": "failed"}


def rerun(*args):
    r = subprocess.run([RERUN, *args], capture_output=True, text=True, stdin=subprocess.DEVNULL, timeout=120)
    if r.returncode != 0:
        raise SystemExit(f"rerun {' '.join(args)} failed: {r.stderr[-2000:]}")
    return r.stdout


def rows(path, store=None):
    """{entity: [(step, {column: value})]} of a store (the first recording by default)."""
    out = {}
    r = RrdReader(path)
    for c in r.stream(store=store):
        batch = c.to_record_batch()
        keep = [k for k in batch.schema.names if k not in ("log_time", "rerun.controls.RowId")]
        b = batch.select(keep).to_pylist()
        for row in b:
            out.setdefault(c.entity_path, []).append((row.get("step"), row))
    for v in out.values():
        v.sort(key=lambda x: -1 if x[0] is None else x[0])
    return out


def at(entity_rows, step, column):
    """The latest value of `column` at or before `step`."""
    val = None
    for s, row in entity_rows:
        if s is not None and s > step:
            break
        if row.get(column) is not None:
            val = row[column]
    return val


def main():
    subprocess.run([RERUN, "analytics", "disable"], capture_output=True, stdin=subprocess.DEVNULL, timeout=120)
    with tempfile.TemporaryDirectory() as d:
        sizes = {}
        for level in ["summary", "edges", "full"]:
            rrd, report = os.path.join(d, f"{level}.rrd"), os.path.join(d, f"{level}.json")
            subprocess.run([VOP, "pairs", IMAGES, "--out", os.path.join(d, "p.txt"), "--rerun", rrd,
                            "--rerun-level", level, "--report", report, "-q"], check=True)
            rerun("rrd", "verify", rrd)
            sizes[level] = os.path.getsize(rrd)
        rep = json.load(open(os.path.join(d, "edges.json")))
        processed = rep["processed"]
        n = len(processed)
        names = sorted(f for f in os.listdir(IMAGES) if f.endswith(".jpg"))

        # The blueprint.
        path = os.path.join(d, "edges.rrd")
        reader = RrdReader(path)
        check(len(reader.blueprints()) == 1, reader.blueprints())
        bp = rows(path, reader.blueprints()[0])
        check("/viewport" in bp, sorted(bp))
        classes = Counter(r["ViewBlueprint:class_identifier"][0] for e, v in bp.items() for _, r in v
                          if r.get("ViewBlueprint:class_identifier"))
        check(classes == Counter({"2D": 2, "TextDocument": 1, "BarChart": 1, "TimeSeries": 1}), classes)

        ent = rows(path)
        # Every processed edge has its outcome.
        out = ent["/edge/outcome"]
        check([s for s, _ in out] == list(range(1, n + 1)), [s for s, _ in out][:5])
        for (s, row), p in zip(out, processed):
            text = row["TextDocument:text"][0]
            check(p["a"] in text and p["b"] in text and WORD[p["outcome"]] in text, (s, p, text))
        # The pair view: exactly at the RANSAC steps; heat maps 16 × 16; inlier lines = inliers.
        ransac = [k + 1 for k, p in enumerate(processed) if p["outcome"] in ("accepted", "failed", "bridge-rejected")]
        img_steps = sorted(s for s, r in ent["/edge/a/image"] if r.get("EncodedImage:blob") is not None)
        check(img_steps == ransac, (img_steps, ransac))
        for who in ("a", "b"):
            fmts = [r["Image:format"][0] for _, r in ent[f"/edge/{who}/heat"] if r.get("Image:format")]
            check(len(fmts) == len(ransac) and all((f["width"], f["height"]) == (16, 16) for f in fmts), fmts[:2])
        off_rows = ent["/edge/b"]
        lines = 0
        for k in ransac:
            strips = at(ent["/edge/matches"], k, "LineStrips2D:strips")
            want = processed[k - 1]["inliers"]
            check(len(strips) == want, (k, len(strips), want))
            off = at(off_rows, k, "Transform3D:translation")[0][0]
            for (xa, ya), (xb, yb) in strips:
                check(0 <= xa <= off and 0 <= ya <= 160 and off <= xb <= off + 160 and 0 <= yb <= 160, (k, xa, xb, off))
            lines += want
        # The candidate bars: the query's ranked scores.
        bars = ent["/candidates/scores"]
        check(len(bars) == n)
        # The final graph: nodes grouped by colour are the report's components; one line per edge
        # of each state.
        colors = at(ent["/graph/nodes"], 10 ** 9, "Points2D:colors")
        check(len(colors) == len(names))
        got = sorted(Counter(colors).values())
        want = sorted([s["size"] for s in rep["scenes"]] + [1] * len(rep["singletons"]))
        check(got == want, (got, want))
        kinds = Counter(e["kind"] for e in rep["edges"])
        for entity, kind in [("tree", "tree"), ("densify", "extra"), ("init", "init")]:
            strips = at(ent[f"/graph/edges/{entity}"], 10 ** 9, "LineStrips2D:strips") or []
            check(len(strips) == kinds.get(kind, 0), (entity, len(strips), kinds))
        failed = at(ent["/graph/edges/failed"], 10 ** 9, "LineStrips2D:strips") or []
        check(len(failed) == sum(p["outcome"] in ("failed", "bridge-rejected", "error") for p in processed))

        # Levels.
        summ, full = rows(os.path.join(d, "summary.rrd")), rows(os.path.join(d, "full.rrd"))
        check("/edge/a/image" not in summ and len(summ["/edge/outcome"]) == n)
        check(len([1 for _, r in full["/edge/a/image"] if r.get("EncodedImage:blob") is not None]) == n)
        check(sizes["summary"] < sizes["edges"] < sizes["full"], sizes)
        live_steps = live_stream(d, n)
        per = {k: v / len(names) / 1024 for k, v in sizes.items()}
        print(f"e2e_rerun: ok ({n} steps, {len(ransac)} with RANSAC, {lines} inlier lines, "
              f"{len(classes)} views); bytes per image: "
              + ", ".join(f"{k} {v:.1f} kB" for k, v in per.items())
              + f"; live stream to a local server: {live_steps} steps")


def live_stream(d, steps):
    """`--rerun-connect`: the same run streamed to a gRPC server on localhost (`rerun --bind
    127.0.0.1 --port P --save FILE`, which writes what it receives); every step arrives. Bounded:
    the server is waited for 60 s, the run 600 s, and the server is stopped in any case."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    live = os.path.join(d, "live.rrd")
    server = subprocess.Popen([RERUN, "--bind", "127.0.0.1", "--port", str(port), "--save", live],
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60
        while True:
            with socket.socket() as c:
                if c.connect_ex(("127.0.0.1", port)) == 0:
                    break
            check(server.poll() is None and time.monotonic() < deadline, "the rerun server did not start")
            time.sleep(0.2)
        subprocess.run([VOP, "pairs", IMAGES, "--out", os.path.join(d, "live.txt"), "-q",
                        "--rerun-connect", f"rerun+http://127.0.0.1:{port}/proxy", "--rerun-level", "edges"],
                       check=True, timeout=600)
    finally:
        server.terminate()
        server.wait(timeout=60)
    # A stream saved by a server that was stopped has no footer (`rrd verify` wants one): read it
    # as the stream it is.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        got = rows(live)
    check(len(got.get("/edge/outcome", [])) == steps, (len(got.get("/edge/outcome", [])), steps))
    return steps


if __name__ == "__main__":
    main()
