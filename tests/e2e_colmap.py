#!/usr/bin/env python3
"""End-to-end tests with the real consumer (pycolmap), run by scripts/test.

1. `vop pairs` on the fixture set, pairs fed to pycolmap's matcher and mapper: the registered-image
   count must equal exhaustive matching's, with fewer pairs.
2. COLMAP-verifier path: pycolmap extracts SIFT into a database, `vop graph --verifier colmap`
   matches and verifies those keypoints and writes matches + two-view geometries into it; pycolmap's
   mapper then reconstructs every fixture image from it without any further matching.
3. The complete database that vop creates from its built-in features (--database) opens in
   pycolmap and its mapper builds a model from it without further matching. (It registers fewer
   images than COLMAP's SIFT does: see docs/evaluation.md.)
"""
import os
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))
import colmap_eval as ce  # noqa: E402

VOP = os.environ.get("VOP_BIN", "target/debug/vop")
IMAGES = "fixtures/sacre_coeur"


def run(args):
    r = subprocess.run([VOP] + args, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"vop {' '.join(args)} failed ({r.returncode}):\n{r.stderr}")
    return r


def main():
    n_images = len([f for f in os.listdir(IMAGES) if f.lower().endswith(".jpg")])
    with tempfile.TemporaryDirectory() as d:
        pairs = os.path.join(d, "pairs.txt")
        vop_db = os.path.join(d, "vop.db")
        run(["pairs", IMAGES, "--out", pairs, "--database", vop_db, "--quiet"])
        n_pairs = sum(1 for line in open(pairs) if line.strip())

        base = os.path.join(d, "base.db")
        ce.extract(base, IMAGES)
        ex_db = os.path.join(d, "exhaustive.db")
        sel_db = os.path.join(d, "selected.db")
        for p in (ex_db, sel_db):
            with open(base, "rb") as src, open(p, "wb") as dst:
                dst.write(src.read())
        ce.match(ex_db)
        ce.match(sel_db, pairs)
        ex, _ = ce.mapping(ex_db, IMAGES, os.path.join(d, "ex"))
        sel, _ = ce.mapping(sel_db, IMAGES, os.path.join(d, "sel"))
        total = n_images * (n_images - 1) // 2
        print(f"exhaustive: {total} pairs -> {ex['registered']} registered; "
              f"vop: {n_pairs} pairs -> {sel['registered']} registered")
        assert n_pairs < total, "vop must select fewer pairs than exhaustive"
        assert sel["registered"] == ex["registered"], (sel["registered"], ex["registered"])

        colmap_db = os.path.join(d, "colmap.db")
        ce.extract(colmap_db, IMAGES, max_features=4096)
        cands = os.path.join(d, "cands.txt")
        run(["index", IMAGES, "--out", os.path.join(d, "i.vopi"), "--quiet"])
        run(["retrieve", os.path.join(d, "i.vopi"), "--out", cands, "--quiet"])
        run(["graph", cands, "--images", IMAGES, "--out", os.path.join(d, "p2.txt"),
             "--verifier", "colmap", "--colmap-db", colmap_db, "--quiet"])
        assert ce.matched_pair_count(colmap_db) > 0
        via_colmap, _ = ce.mapping(colmap_db, IMAGES, os.path.join(d, "via_colmap"))
        print(f"COLMAP features + vop verification, no further matching: "
              f"{via_colmap['registered']} registered, {via_colmap['points3D']} points")
        assert via_colmap["registered"] == n_images, via_colmap

        direct, _ = ce.mapping(vop_db, IMAGES, os.path.join(d, "direct"))
        print(f"vop built-in features database, no further matching: {direct['registered']} registered, "
              f"{direct['points3D']} points")
        assert direct["registered"] >= 3, direct
    print("e2e_colmap: ok")


if __name__ == "__main__":
    main()
