#!/usr/bin/env python3
"""End-to-end tests with the real consumer (pycolmap), run by scripts/test.

1. `vop pairs` on the fixture set, pairs fed to pycolmap's matcher and mapper: the registered-image
   count must equal exhaustive matching's, with fewer pairs.
2. COLMAP-verifier path: pycolmap extracts SIFT into a database, `vop graph --verifier colmap`
   matches and verifies those keypoints and writes matches + two-view geometries into it; pycolmap's
   mapper then reconstructs every fixture image from it without any further matching.
3. The complete database that vop creates from its built-in features (--database) opens in
   pycolmap and its mapper registers every fixture photo from it without further matching. Its
   decisions are those of a run without --database (same pairs as with the preset's
   densification and give-up rule, `--extra 3 --max-failures 0`), and its matches are denser than
   the decisions' inliers (8 192 keypoints; each edge re-matched at ratio 0.9 under its verified
   geometry: more matches than `--no-rematch`'s on the same edges).
4. Forward motion (fixtures/lund_forward): vop's relative pose per edge against COLMAP's own, and the
   report's missing start pair with its mapper hint.
5. COLMAP's features as the input (extract → `vop pairs --colmap-db` → mapper): the bag-of-words
   embedder and the verifier read COLMAP's SIFT, the verified geometries go into the same database and
   the mapper registers every photo with no matcher (the edges re-matched under their geometry); the same run on a folder of *empty* files with the
   photos' names gives the same pairs, so vop decoded and extracted nothing.
"""
import json
import os
import sqlite3
import subprocess
import tempfile

from eval import common as ce
from tests.e2e import check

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
        run(["pairs", IMAGES, "--out", pairs, "--quiet"])
        n_pairs = sum(1 for line in open(pairs) if line.strip())
        db_pairs = os.path.join(d, "db_pairs.txt")
        run(["pairs", IMAGES, "--out", db_pairs, "--database", vop_db, "--quiet"])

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
        check(n_pairs < total, "vop must select fewer pairs than exhaustive")
        check(sel["registered"] == ex["registered"], (sel["registered"], ex["registered"]))

        colmap_db = os.path.join(d, "colmap.db")
        ce.extract(colmap_db, IMAGES, max_features=4096)
        cands = os.path.join(d, "cands.txt")
        run(["index", IMAGES, "--out", os.path.join(d, "i.vopi"), "--quiet"])
        run(["retrieve", os.path.join(d, "i.vopi"), "--out", cands, "--quiet"])
        run(["graph", cands, "--images", IMAGES, "--out", os.path.join(d, "p2.txt"),
             "--verifier", "colmap", "--colmap-db", colmap_db, "--quiet"])
        check(ce.matched_pair_count(colmap_db) > 0)
        via_colmap, _ = ce.mapping(colmap_db, IMAGES, os.path.join(d, "via_colmap"))
        print(f"COLMAP features + vop verification, no further matching: "
              f"{via_colmap['registered']} registered, {via_colmap['points3D']} points")
        check(via_colmap["registered"] == n_images, via_colmap)

        # The preset changes only what the database holds, not a single decision.
        same_builder = os.path.join(d, "extra3.txt")
        rep = os.path.join(d, "extra3.json")
        run(["pairs", IMAGES, "--out", same_builder, "--extra", "3", "--max-failures", "0", "--report", rep,
             "--quiet"])
        check(open(same_builder).read() == open(db_pairs).read(), "--database changed a decision")
        decided = sum(e["inliers"] for e in json.load(open(rep))["edges"])
        con = sqlite3.connect(vop_db)
        most_kp = con.execute("SELECT MAX(rows) FROM keypoints").fetchone()[0]
        exported = con.execute("SELECT SUM(rows) FROM two_view_geometries").fetchone()[0]
        cams = con.execute("SELECT COUNT(*) FROM cameras").fetchone()[0]
        con.close()
        print(f"--database: up to {most_kp} keypoints per photo, {exported} exported matches "
              f"against {decided} decision inliers, {cams} cameras")
        check(most_kp > 2048 and exported > 1.5 * decided, (most_kp, exported, decided))
        # Re-matching: the same edges, more matches (measured 9 063 against 7 208 without it).
        unguided_db = os.path.join(d, "unguided.db")
        run(["pairs", IMAGES, "--out", os.path.join(d, "unguided.txt"), "--database", unguided_db,
             "--no-rematch", "--quiet"])
        con = sqlite3.connect(unguided_db)
        unguided = con.execute("SELECT SUM(rows), COUNT(*) FROM two_view_geometries WHERE rows > 0").fetchone()
        con.close()
        con = sqlite3.connect(vop_db)
        guided = con.execute("SELECT SUM(rows), COUNT(*) FROM two_view_geometries WHERE rows > 0").fetchone()
        con.close()
        print(f"--database: {guided[0]} matches on {guided[1]} edges re-matched, "
              f"{unguided[0]} on {unguided[1]} with --no-rematch")
        check(guided[1] == unguided[1] and guided[0] > 1.15 * unguided[0], (guided, unguided))
        for seed in range(6):
            direct, _ = ce.mapping(vop_db, IMAGES, os.path.join(d, f"direct{seed}"), seed=seed)
            print(f"vop built-in features database, no further matching, mapper seed {seed}: "
                  f"{direct['registered']} registered, {direct['points3D']} points")
            # Measured 10 of 10 on each of seeds 0-19 (one mapper thread; eval/database_seeds.py).
            # With --no-rematch 13 of 20 (the previous extractor: 18 of 20), the failing seeds
            # ending at 2 photos; 2048 keypoints and one extra edge per photo: 6, 3, 3.
            check(direct["registered"] == n_images, direct)
    forward_motion_geometry()
    colmap_features_pipeline()
    print("e2e_colmap: ok")


def colmap_features_pipeline():
    names = sorted(f for f in os.listdir(IMAGES) if f.lower().endswith(".jpg"))
    with tempfile.TemporaryDirectory() as d:
        db = os.path.join(d, "colmap.db")
        ce.extract(db, IMAGES, max_features=4096)
        copy = os.path.join(d, "copy.db")
        with open(db, "rb") as src, open(copy, "wb") as dst:
            dst.write(src.read())
        check(ce.matched_pair_count(db) == 0)
        pairs, rep = os.path.join(d, "pairs.txt"), os.path.join(d, "r.json")
        run(["pairs", IMAGES, "--colmap-db", db, "--out", pairs, "--report", rep, "--quiet"])
        r = json.load(open(rep))
        check(r["verifier"]["kind"] == "colmap" and r["retrieval"]["embedder"]["name"] == "builtin-bow", r["verifier"]["kind"])
        n_pairs = sum(1 for line in open(pairs) if line.strip())
        check(ce.matched_pair_count(db) > 0)
        rec, _ = ce.mapping(db, IMAGES, os.path.join(d, "m"))
        print(f"extract -> vop pairs --colmap-db -> mapper: {n_pairs} pairs, {rec['registered']} of {len(names)} "
              f"registered, {rec['points3D']} points, no matcher")
        # Measured: 10 of 10 on mapper seeds 0-9 with the re-matching of each edge under its
        # geometry (11 190 matches), 9 of 10 on each with --no-rematch (8 916: one photo keeps only
        # 18-27-inlier edges), as before the re-matching with or without the preset's 3 extra edges.
        check(rec["registered"] == len(names), rec)
        # Empty files with the photos' names: nothing to decode, the same pairs.
        empty = os.path.join(d, "empty")
        os.makedirs(empty)
        for n in names:
            open(os.path.join(empty, n), "wb").close()
        pairs2 = os.path.join(d, "pairs2.txt")
        # No memory for COLMAP's features either: each is read from the database whenever needed;
        # nor for the index of their words: it is built in a file and memory-mapped; nor for the
        # verifications' matches: the export reads every one back from disk.
        run(["pairs", empty, "--colmap-db", copy, "--out", pairs2, "--quiet", "--feature-memory", "0",
             "--index-memory", "0", "--verification-memory", "0"])
        check(open(pairs2).read() == open(pairs).read(), "a run on empty files must give the same pairs")
        rows = lambda path, table: sqlite3.connect(path).execute(f"SELECT * FROM {table} ORDER BY pair_id").fetchall()
        for table in ("matches", "two_view_geometries"):
            check(rows(copy, table) == rows(db, table), f"{table} differ with no feature, index or verification memory")
        check(not [f for f in os.listdir(d) if f.startswith(".vop-")], "temporary files left behind")
        print("extract -> vop pairs --colmap-db: same pairs and database rows from empty files (vop decoded "
              "nothing) with no feature, index or verification memory")


def colmap_pose(db, a, b):
    """COLMAP's own relative pose of the verified pair (a, b) from its matches: (inliers,
    triangulation angle °, |t_z|, rotation °), as its mapper estimates an initial pair."""
    import numpy as np
    import pycolmap
    imgs = {i.name: i for i in db.read_all_images()}
    cams = {c.camera_id: c for c in db.read_all_cameras()}
    i1, i2 = imgs[a], imgs[b]
    m = db.read_two_view_geometry(i1.image_id, i2.image_id).inlier_matches
    c1, c2 = cams[i1.camera_id], cams[i2.camera_id]
    k1 = db.read_keypoints(i1.image_id)[:, :2]
    k2 = db.read_keypoints(i2.image_id)[:, :2]
    opts = pycolmap.TwoViewGeometryOptions()
    opts.ransac.random_seed = 0
    g = pycolmap.estimate_calibrated_two_view_geometry(c1, k1, c2, k2, m, opts)
    pycolmap.estimate_two_view_geometry_pose(c1, k1, c2, k2, g)
    r = g.cam2_from_cam1.rotation.matrix()
    t = np.asarray(g.cam2_from_cam1.translation)
    t = t / np.linalg.norm(t)
    rot = np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
    return len(m), float(np.degrees(g.tri_angle)), float(abs(t[2])), float(rot)


def forward_motion_geometry():
    """4. Forward motion (12 consecutive photos down a street, shuffled names): vop's relative pose
    of every strong verified edge agrees with COLMAP's own estimate from its SIFT matches (forward
    motion, rotation, triangulation angle), no pair meets COLMAP's start criteria (its baseline is
    along the optical axis), and the report says so with mapper settings that admit a start."""
    import json
    import pycolmap
    images = "fixtures/lund_forward"
    with tempfile.TemporaryDirectory() as d:
        pairs, rep, geo = (os.path.join(d, f) for f in ("pairs.txt", "report.json", "geometry.txt"))
        run(["pairs", images, "--out", pairs, "--report", rep, "--save-geometry", geo, "--quiet"])
        ours = {}
        for line in open(geo):
            if not line.startswith("#"):
                a, b, n, angle, fwd, rot, _ = line.split()
                if angle != "-":
                    ours[(a, b)] = (int(n), float(angle), float(fwd), float(rot))
        db_path = os.path.join(d, "db.db")
        ce.extract(db_path, images, max_features=8192)
        ce.match(db_path, pairs)
        db = pycolmap.Database.open(db_path)
        selected = {tuple(sorted(line.split())) for line in open(pairs) if line.strip()}
        compared = 0
        for (a, b), (n, angle, fwd, rot) in sorted(ours.items()):
            if (a, b) not in selected:
                continue
            cn, cangle, cfwd, crot = colmap_pose(db, a, b)
            if cn < 200:
                continue  # weak pairs: either estimate may wander
            compared += 1
            print(f"  {a} {b}: vop {n} inliers, {angle:.2f}°, |t_z| {fwd:.3f}, R {rot:.2f}° | "
                  f"COLMAP {cn}, {cangle:.2f}°, {cfwd:.3f}, {crot:.2f}°")
            check(abs(fwd - cfwd) < 0.01, (a, b, fwd, cfwd))
            check(abs(rot - crot) < 1.0, (a, b, rot, crot))
            check(abs(angle - cangle) < 1.0, (a, b, angle, cangle))
            check(fwd > 0.95 and cfwd > 0.95, "the fixture is forward motion")
        check(compared >= 5, compared)
        report = json.load(open(rep))
        check(report["stats"]["init_missing"] == 1, report["stats"])
        scene = report["initial_pairs"][0]
        check(scene["size"] == 12 and scene["pair"] is None, scene)
        hint = scene["mapper_hint"]
        check(hint["init_max_forward_motion"] == 1.0, hint)
        check(0 < hint["init_min_tri_angle"] < 16, hint)
        print(f"forward motion: {compared} strong pairs agree with COLMAP's pose; no start pair, hint {hint}")


if __name__ == "__main__":
    main()
