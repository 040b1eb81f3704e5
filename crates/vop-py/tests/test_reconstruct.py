"""vop.reconstruct: the closed loop's choices on hand-made graphs, and the whole pipeline with the
real consumer (pycolmap) on the bundled photos."""

import json
import shutil

import pytest

import vop
from vop import closed_loop as rc


def test_ties_prefer_candidates_then_transitive_partners():
    # x is unregistered; a, b, c registered; q an unregistered verified partner of x.
    registered = {"a", "b", "c"}
    component = {"a", "b", "c", "q", "x"}
    cands = {"x": [("b", 1), ("q", 2), ("a", 5)]}
    verified = {"x": {"q": 40}, "q": {"x": 40, "c": 300, "a": 20}, "a": {"q": 20}, "c": {"q": 300}}
    matched = {("b", "x"), ("q", "x")}  # x–b was matched already (and failed)
    ties = rc._ties("x", registered, cands, verified, matched, component)
    # Transitive first: c through q (path strength min(40, 300) = 40), then a through q (20);
    # then candidates: a is not repeated, b is already matched.
    assert ties == [("c", "x"), ("a", "x")]


def test_ties_stay_inside_the_component():
    ties = rc._ties("x", {"a", "z"}, {"x": [("z", 1), ("a", 2)]}, {}, set(), {"a", "x"})
    assert ties == [("a", "x")]


def test_starts_take_two_hop_pairs_strongest_first():
    comp = rc._Component(["a", "b", "c", "d"], None, (100, 16.0, 0.95))
    verified = {"b": {"a": 50, "c": 200, "d": 30}, "a": {"b": 50}, "c": {"b": 200}, "d": {"b": 30}}
    starts = rc._starts(comp, {}, verified, matched={("a", "b"), ("b", "c"), ("b", "d")})
    # Through b: a–c (min 50), a–d (30), c–d (30); strongest first, then by name.
    assert starts == [("a", "c"), ("a", "d"), ("c", "d")]


def test_components_take_the_initial_pair_and_its_relaxation():
    report = {
        "scenes": [{"size": 3, "images": ["a", "b", "c"]}, {"size": 2, "images": ["d", "e"]},
                   {"size": 1, "images": ["f"]}],
        "initial_pairs": [
            {"first_image": "a", "pair": ["a", "c"], "relaxation": 2, "mapper_hint": None},
            {"first_image": "d", "pair": None, "relaxation": None,
             "mapper_hint": {"start_pair": ["d", "e"], "init_min_num_inliers": 30,
                             "init_min_tri_angle": 1.5, "init_max_forward_motion": 1.0}},
        ],
    }
    comps = rc._components(report)
    assert [c.images for c in comps] == [["a", "b", "c"], ["d", "e"]]
    assert comps[0].init_pair == ("a", "c") and comps[0].thresholds == (50, 8.0, 0.95)
    assert comps[1].init_pair is None and comps[1].thresholds == (30, 1.5, 1.0)


def test_matcher_is_checked(tmp_path, fixtures):
    with pytest.raises(ValueError, match="matcher"):
        vop.reconstruct(fixtures / "fountain", tmp_path, matcher="exhaustive")


def test_a_users_database_is_copied_whole_and_never_touched(tmp_path):
    """SQLite's backup API, read-only on the source: rows still in the WAL file are copied (a file
    copy misses them), and the user's files come back byte for byte."""
    import sqlite3

    user = tmp_path / "user.db"
    con = sqlite3.connect(user)
    con.execute("PRAGMA journal_mode=WAL")
    con.execute("PRAGMA wal_autocheckpoint=0")
    con.execute("CREATE TABLE images (image_id INTEGER PRIMARY KEY, name TEXT)")
    con.executemany("INSERT INTO images VALUES (?, ?)", [(i, f"{i}.jpg") for i in range(1, 6)])
    con.commit()  # left open: the rows stay in user.db-wal, not in user.db
    # The database and its WAL (the -shm index is SQLite's shared memory, rewritten by any reader).
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if not p.name.endswith("-shm")}
    assert (tmp_path / "user.db-wal").stat().st_size > 0
    plain = tmp_path / "plain.db"
    shutil.copy(user, plain)
    with pytest.raises(sqlite3.OperationalError):
        sqlite3.connect(plain).execute("SELECT COUNT(*) FROM images").fetchone()
    out = tmp_path / "out"
    out.mkdir()
    rc.copy_database(user, out / "database.db")
    got = sqlite3.connect(out / "database.db").execute("SELECT COUNT(*) FROM images").fetchone()[0]
    assert got == 5
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.name in before} == before
    con.close()
    with pytest.raises(vop.VopError, match="cannot read it"):
        (tmp_path / "junk.db").write_bytes(b"not a database at all" * 100)
        rc.copy_database(tmp_path / "junk.db", out / "x.db")


def test_a_database_inside_the_output_is_refused_before_anything_is_written(tmp_path, fixtures):
    out = tmp_path / "out"
    out.mkdir()
    (out / "database.db").write_bytes(b"the user's")
    for matcher in ("colmap", "vop"):
        with pytest.raises(vop.VopError, match="outside the output folder"):
            vop.reconstruct(fixtures / "fountain", out, matcher=matcher, database=out / "database.db")
    assert (out / "database.db").read_bytes() == b"the user's"


@pytest.mark.parametrize("matcher", ["colmap", "vop"])
def test_reconstruct_registers_the_fountain_in_colmaps_layout(tmp_path, fixtures, matcher):
    pycolmap = pytest.importorskip("pycolmap")
    # One thread: COLMAP's mapper is reproducible for a seed only then.
    res = vop.reconstruct(fixtures / "fountain", tmp_path / "out", seed=0, threads=1, matcher=matcher,
                          max_features=2048)
    assert res.registered == 11, res.rounds
    model = pycolmap.Reconstruction(str(tmp_path / "out" / "sparse" / "0"))
    assert model.num_reg_images() == 11
    summary = json.loads((tmp_path / "out" / "reconstruct.json").read_text())
    assert summary["format"] == "vop-reconstruct" and summary["version"] == 1
    # The loop stays within the bound; vop's own pairs may exceed it (the --database preset's loops).
    assert summary["matched_pairs"] <= max(summary["budget"], summary["vop_pairs"])
    assert summary["components"][0]["registered"] == 11
    pairs = vop.read_pairs(tmp_path / "out" / "pairs.txt")
    assert len(pairs) == summary["matched_pairs"]


def test_the_loop_registers_what_a_bare_forest_leaves_out(tmp_path, fixtures):
    """The spanning forest alone (no loops, no initial pair) of the forward-moving street: the
    mapper cannot hold every photo on it; the loop's rounds add pairs only for what is missing,
    never a pair twice, within the budget, and register more than the first mapping."""
    pytest.importorskip("pycolmap")
    images = tmp_path / "images"
    shutil.copytree(fixtures / "lund_forward", images)
    res = vop.reconstruct(images, tmp_path / "out", seed=0, threads=1, max_features=4096,
                          select="verified", no_init_pair=True, extra=0)
    summary = json.loads((tmp_path / "out" / "reconstruct.json").read_text())
    first = sum(c["registered"] for c in summary["components"]) if not res.rounds else res.rounds[0]["registered_before"]
    assert res.rounds, f"the forest alone registered everything: {summary['components']}"
    seen = {tuple(sorted(p)) for p in vop.read_pairs(tmp_path / "out" / "vop" / "pairs.txt")}
    for r in res.rounds:
        pairs = {tuple(p) for p in r["pairs"]}
        assert not pairs & seen, "a pair matched twice"
        seen |= pairs
        assert r["registered_after"] >= r["registered_before"]
    assert summary["matched_pairs"] <= summary["budget"]
    assert res.registered > first, res.rounds


def test_the_command_line_twin_explains_itself_and_refuses_bad_input(tmp_path):
    import subprocess
    import sys
    help_text = subprocess.run([sys.executable, "-m", "vop", "reconstruct", "--help"], capture_output=True,
                               text=True, check=True).stdout
    assert "--matcher" in help_text and "--max-pairs-per-image" in help_text
    bad = subprocess.run([sys.executable, "-m", "vop", "reconstruct", str(tmp_path / "nothing"), str(tmp_path / "out")],
                         capture_output=True, text=True)
    assert bad.returncode == 1 and "error:" in bad.stderr and "nothing" in bad.stderr, bad.stderr
