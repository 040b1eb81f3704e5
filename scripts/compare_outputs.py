#!/usr/bin/env python3
"""Byte-identity check for refactors: run one fixed set of vop commands and fingerprint every output.

    # before the change (any build of the old tree):
    python3 scripts/compare_outputs.py run --vop OLD/target/debug/vop --out /tmp/before
    # after:
    python3 scripts/compare_outputs.py run --vop target/debug/vop --out /tmp/after
    python3 scripts/compare_outputs.py diff /tmp/before/manifest.json /tmp/after/manifest.json

Each scenario runs vop with a fixed seed and records, per output, the SHA-256 of its bytes (pairs,
candidates, index, geometry files, reports), every table of a COLMAP database as sorted rows, the
exit code and the stderr lines that name skipped files. The fixtures and the mixed folder of every
shared set (../shared/data/*/images, one sub-folder per set, symlinked) are the inputs.
"""
import argparse
import hashlib
import json
import os
import sqlite3
import subprocess
import sys
import time

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
DATA = os.path.abspath(os.path.join(ROOT, "..", "shared", "data"))


def sha(path, work):
    """SHA-256 of the file; in text outputs (reports name skipped files by path) the work folder
    is replaced by `WORK` first, so runs into different folders compare."""
    with open(path, "rb") as f:
        data = f.read()
    if path.endswith(".json"):
        data = data.replace(work.encode(), b"WORK")
    return hashlib.sha256(data).hexdigest()


def db_rows(path):
    """Every table as a digest of its sorted rows (blobs included): file bytes differ by page layout."""
    con = sqlite3.connect(path)
    out = {}
    for (t,) in con.execute("SELECT name FROM sqlite_master WHERE type='table' ORDER BY name"):
        rows = sorted(repr(r) for r in con.execute(f"SELECT * FROM {t}"))
        out[t] = {"rows": len(rows), "sha256": hashlib.sha256("\n".join(rows).encode()).hexdigest()}
    con.close()
    return out


def mixed_folder(work):
    """One folder holding every shared set as a sub-folder (symlinks to the originals)."""
    d = os.path.join(work, "mixed")
    os.makedirs(d, exist_ok=True)
    for s in sorted(os.listdir(DATA)):
        src = os.path.join(DATA, s, "images")
        if os.path.isdir(src) and not os.path.exists(os.path.join(d, s)):
            os.symlink(src, os.path.join(d, s))
    return d


def bad_folder(work):
    """Four fixture photos plus a truncated JPEG, an empty PNG and a name a pairs file cannot hold."""
    import shutil
    d = os.path.join(work, "bad")
    os.makedirs(d, exist_ok=True)
    src = os.path.join(ROOT, "fixtures", "fountain")
    names = sorted(os.listdir(src))[:4]
    for n in names:
        shutil.copy(os.path.join(src, n), os.path.join(d, n))
    data = open(os.path.join(src, names[0]), "rb").read()
    open(os.path.join(d, "broken.jpg"), "wb").write(data[: len(data) // 3])
    open(os.path.join(d, "empty.png"), "wb").close()
    shutil.copy(os.path.join(src, names[1]), os.path.join(d, "with space.jpg"))
    return d


def scenarios(work, mixed, ort):
    f = lambda *p: os.path.join(ROOT, "fixtures", *p)  # noqa: E731
    w = lambda *p: os.path.join(work, *p)  # noqa: E731
    s = [
        # name, argv (without the binary), outputs to fingerprint
        ("fountain-pairs", ["pairs", f("fountain"), "--out", w("f.pairs"), "--report", w("f.json"),
                            "--database", w("f.db"), "--save-index", w("f.vopi"), "--save-geometry", w("f.geo"),
                            "--save-candidates", w("f.cand")],
         ["f.pairs", "f.json", "f.db", "f.vopi", "f.geo", "f.cand"]),
        ("fountain-index", ["index", f("fountain"), "--out", w("fi.vopi")], ["fi.vopi"]),
        ("fountain-index-map", ["index", f("fountain"), "--out", w("fm.vopi"), "--map-weights", "--map-sample", "5"],
         ["fm.vopi"]),
        ("fountain-retrieve", ["retrieve", w("fi.vopi"), "--out", w("fr.cand"), "-k", "5"], ["fr.cand"]),
        ("fountain-retrieve-ref", ["retrieve", w("fi.vopi"), "--out", w("frr.cand"), "--mode", "reference",
                                   "--tfidf", "on", "--prefilter", "4", "--search", "kdtree"], ["frr.cand"]),
        ("fountain-retrieve-map", ["retrieve", w("fm.vopi"), "--out", w("frm.cand"), "--tfidf", "map"], ["frm.cand"]),
        ("fountain-graph", ["graph", w("fr.cand"), "--images", f("fountain"), "--out", w("fg.pairs"),
                            "--report", w("fg.json"), "--format", "hloc", "--select", "verified",
                            "--save-geometry", w("fg.geo")], ["fg.pairs", "fg.json", "fg.geo"]),
        ("fountain-replay", ["graph", w("fr.cand"), "--images", f("fountain"), "--out", w("fp.pairs"),
                             "--verifier", "replay", "--replay", w("fg.geo"), "--report", w("fp.json")],
         ["fp.pairs", "fp.json"]),
        ("fountain-colmapdb", ["graph", w("f.cand"), "--images", f("fountain"), "--out", w("fc.pairs"),
                               "--verifier", "colmap", "--colmap-db", w("f.db"), "--report", w("fc.json")],
         ["fc.pairs", "fc.json"]),
        ("fountain-paper", ["pairs", f("fountain"), "--out", w("fpp.pairs"), "--paper", "--embedder", "grad",
                            "--report", w("fpp.json")], ["fpp.pairs", "fpp.json"]),
        ("fountain-hist", ["pairs", f("fountain"), "--out", w("fh.pairs"), "--embedder", "histogram",
                           "--densify", "angle", "--no-upsample", "--uncalibrated"], ["fh.pairs"]),
        ("sacre-pairs", ["pairs", f("sacre_coeur"), "--out", w("s.pairs"), "--format", "hloc", "--report",
                         w("s.json"), "--seed", "3", "--order", "score"], ["s.pairs", "s.json"]),
        ("lund-pairs", ["pairs", f("lund_forward"), "--out", w("l.pairs"), "--report", w("l.json")],
         ["l.pairs", "l.json"]),
        ("drone-pairs", ["pairs", f("drone_gps"), "--out", w("d.pairs"), "--report", w("d.json")],
         ["d.pairs", "d.json"]),
        ("odd-pairs", ["pairs", f("odd"), "--out", w("o.pairs"), "--report", w("o.json")], ["o.pairs", "o.json"]),
        ("bad-files", ["pairs", bad_folder(work), "--out", w("b.pairs"), "--report", w("b.json")],
         ["b.pairs", "b.json"]),
        ("missing-dir", ["pairs", w("does-not-exist"), "--out", w("m.pairs")], []),
        ("mixed-pairs", ["pairs", mixed, "--out", w("x.pairs"), "--report", w("x.json"), "--database", w("x.db"),
                         "--save-index", w("x.vopi"), "--save-candidates", w("x.cand")],
         ["x.pairs", "x.json", "x.db", "x.vopi", "x.cand"]),
    ]
    if ort:
        s.append(("onnx-index", ["index", f("fountain"), "--out", w("on.vopi"), "--embedder", "onnx",
                                 "--model", f("tiny_vit.onnx"), "--ort-lib", ort], ["on.vopi"]))
        s.append(("onnx-retrieve", ["retrieve", w("on.vopi"), "--out", w("on.cand")], ["on.cand"]))
    return s


def run(a):
    work = os.path.abspath(a.out)
    os.makedirs(work, exist_ok=True)
    mixed = mixed_folder(work)
    manifest = {}
    for name, argv, outs in scenarios(work, mixed, a.ort_lib):
        if a.only and name not in a.only.split(","):
            continue
        t = time.time()
        r = subprocess.run([a.vop, *argv, "-q"], capture_output=True, text=True)
        entry = {"exit": r.returncode,
                 "stderr": [ln.replace(work, "WORK").replace(ROOT, "ROOT") for ln in r.stderr.splitlines()]}
        for o in outs:
            p = os.path.join(work, o)
            if not os.path.exists(p):
                entry[o] = "missing"
            elif o.endswith(".db"):
                entry[o] = db_rows(p)
            else:
                entry[o] = sha(p, work)
        manifest[name] = entry
        print(f"{name}: exit {r.returncode} ({time.time() - t:.1f} s)", file=sys.stderr)
    with open(os.path.join(work, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1, sort_keys=True)


def diff(a):
    x, y = (json.load(open(p)) for p in (a.before, a.after))
    bad = 0
    for name in sorted(set(x) | set(y)):
        if x.get(name) != y.get(name):
            bad += 1
            print(f"DIFFERENT {name}:\n  before {json.dumps(x.get(name))}\n  after  {json.dumps(y.get(name))}")
        else:
            print(f"identical {name} ({len(x[name]) - 2} outputs)")
    print(f"{len(set(x) | set(y)) - bad} identical, {bad} different")
    return 1 if bad else 0


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--vop", default=os.path.join(ROOT, "target", "debug", "vop"))
    r.add_argument("--out", required=True)
    r.add_argument("--ort-lib", default=os.environ.get("ORT_DYLIB_PATH"))
    r.add_argument("--only", help="comma-separated scenario names")
    d = sub.add_parser("diff")
    d.add_argument("before")
    d.add_argument("after")
    a = ap.parse_args()
    sys.exit(run(a) if a.cmd == "run" else diff(a))


if __name__ == "__main__":
    main()
