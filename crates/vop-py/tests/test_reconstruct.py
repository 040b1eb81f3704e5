"""vop.reconstruct: the loop's choices on hand-made graphs, the loop itself on a scripted mapper, the
output folder's state, and the whole tool with the real consumer (pycolmap) on the bundled photos."""

import json
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest

import vop
from vop.reconstruct import database, output, relax, rounds, run, scenes, settings, state

# -- the loop's choices ----------------------------------------------------------------------------


def test_ties_prefer_transitive_partners_then_candidates():
    # x is unregistered; a, b, c registered; q an unregistered verified partner of x.
    registered = {"a", "b", "c"}
    component = {"a", "b", "c", "q", "x"}
    cands = {"x": [("b", 1), ("q", 2), ("a", 5)]}
    verified = {"x": {"q": 40}, "q": {"x": 40, "c": 300, "a": 20}, "a": {"q": 20}, "c": {"q": 300}}
    matched = {("b", "x"), ("q", "x")}  # x–b was matched already (and failed)
    ties = rounds.ties("x", registered, cands, verified, matched, component)
    # Transitive first: c through q (path strength min(40, 300) = 40), then a through q (20);
    # then candidates: a is not repeated, b is already matched.
    assert ties == [("c", "x"), ("a", "x")]


def test_ties_stay_inside_the_component():
    assert rounds.ties("x", {"a", "z"}, {"x": [("z", 1), ("a", 2)]}, {}, set(), {"a", "x"}) == [("a", "x")]


def test_starts_take_two_hop_pairs_strongest_first():
    comp = scenes.Component(0, ["a", "b", "c", "d"])
    verified = {"b": {"a": 50, "c": 200, "d": 30}, "a": {"b": 50}, "c": {"b": 200}, "d": {"b": 30}}
    starts = rounds.starts(comp, {}, verified, matched={("a", "b"), ("b", "c"), ("b", "d")})
    # Through b: a–c (min 50), a–d (30), c–d (30); strongest first, then by name.
    assert starts == [("a", "c"), ("a", "d"), ("c", "d")]


def test_the_budget_is_shared_round_robin():
    wanted = {0: [("a", "b"), ("a", "c"), ("a", "d")], 1: [("x", "y"), ("a", "b"), ("x", "z")]}
    # Scene 1's second wish is scene 0's first: taken once, and scene 1 gets its next one instead.
    assert rounds.share(wanted, 4) == [("a", "b"), ("x", "y"), ("a", "c"), ("x", "z")]
    assert rounds.share(wanted, 0) == []


def test_scenes_are_the_labels_with_the_reports_start():
    report = {
        "scenes": [{"size": 3, "images": ["c", "a", "b"]}, {"size": 2, "images": ["d", "e"]}],
        "initial_pairs": [
            {"first_image": "c", "pair": ["a", "c"], "relaxation": 2, "mapper_hint": None},
            {"first_image": "d", "pair": None, "relaxation": None,
             "mapper_hint": {"start_pair": ["d", "e"], "init_min_num_inliers": 30,
                             "init_min_tri_angle": 1.5, "init_max_forward_motion": 1.0}},
        ],
    }
    labels = {"a": "scene_0", "b": "scene_0", "c": "scene_0", "d": "scene_1", "e": "scene_1", "f": None}
    comps = scenes.components(labels, report)
    # The report's (content) order inside a scene, not names; outliers (f) are not mapped.
    assert [(c.scene, c.images) for c in comps] == [(0, ["c", "a", "b"]), (1, ["d", "e"])]
    assert comps[0].init_pair == ("a", "c") and comps[0].thresholds == (50, 8.0, 0.95)
    assert comps[1].init_pair is None and comps[1].thresholds == (30, 1.5, 1.0)


def test_relaxation_is_for_a_scene_that_cannot_start_stalls_with_pairs_or_is_blocked_by_its_floors():
    comp = scenes.Component(0, ["a", "b", "c", "d"])
    assert relax.should_relax("auto", comp)  # no model: cannot start
    comp.models = [_Model({"a", "b", "c"})]
    assert not relax.should_relax("auto", comp), "growing, or out of pairs: no reason to relax"
    # d holds no verified pair to the model: nothing the relaxed floors could use.
    assert relax.tied_out(comp, {"a": {"b": 200}, "b": {"a": 200}}) == []
    # d holds one, and no new pair comes for it: blocked by the floors.
    tied = {"a": {"b": 200, "d": 40}, "b": {"a": 200}, "d": {"a": 40}}
    assert relax.tied_out(comp, tied) == ["d"]
    assert relax.should_relax("auto", comp, blocked=True)
    comp.stalled = True
    assert relax.should_relax("auto", comp)
    assert not relax.should_relax("never", comp)
    assert not relax.should_relax("never", comp, blocked=True)
    comp.relax_refused = "its rotations disagree"
    assert not relax.should_relax("auto", comp), "a refused relaxation is not tried again"


# -- the loop, on a scripted mapper ------------------------------------------------------------------


class _Pose:
    def __init__(self, r):
        self.rotation = type("R", (), {"matrix": lambda _self, r=r: r})()


class _Camera:
    def has_bogus_params(self, *_bounds):
        return False


class _Image:
    camera_id = 0

    def __init__(self, name, r):
        self.name, self.has_pose, self._r = name, True, r
        self.frame_id = name

    def cam_from_world(self):
        return _Pose(self._r)


class _Model:
    """What the loop reads of a pycolmap.Reconstruction: registered photos, their rotations."""

    def __init__(self, names, rotations=None, reproj=0.8, track=4.0):
        if isinstance(names, _Model):  # pycolmap.Reconstruction(other): a copy
            other = names
            names, rotations, reproj, track = set(other.rotations), other.rotations, other.reproj, other.track
        self.rotations = {n: (rotations or {}).get(n, np.eye(3)) for n in names}
        self.images = {i: _Image(n, self.rotations[n]) for i, n in enumerate(sorted(names))}
        self.reproj, self.track = reproj, track
        self.cameras = {0: _Camera()}

    def deregister_frame(self, frame_id):
        self.images = {i: img for i, img in self.images.items() if img.frame_id != frame_id}
        self.rotations.pop(frame_id)

    def num_reg_images(self):
        return len(self.images)

    def compute_mean_reprojection_error(self):
        return self.reproj

    def compute_mean_track_length(self):
        return self.track

    def write(self, path):
        Path(path, "names.txt").write_text("\n".join(i.name for i in self.images.values()))


def _rot_z(deg):
    t = np.radians(deg)
    return np.array([[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1.0]])


class _Mapper:
    """Registers what ``script(comp, start)`` says; counts its calls and whether floors were relaxed."""

    def __init__(self, script):
        self.script, self.calls, self.matched, self.fixed = script, [], [], []

    def map(self, comp, ids, work, seed, start=None, fix_existing=False):
        self.calls.append((comp.relaxed, start is not None))
        self.fixed.append(fix_existing)
        return self.script(comp, start)

    def match(self, path):
        self.matched.append(path)


class _Db:
    def __init__(self, geo, rotations=None):
        self.geo, self.rot = dict(geo), rotations or {}

    def geometries(self):
        return dict(self.geo)

    def relative_rotations(self, model):
        return dict(self.rot)


def _call(tmp_path, mapper, db, relax_mode="auto", max_rounds=6, room=100):
    s = settings.Settings(seed=0, matcher="colmap", mapper="incremental", relax=relax_mode, max_features=8192, top_k=10,
                          max_rounds=max_rounds, pairs_per_round=2, max_pairs_per_image=3.0, camera_model=None,
                          single_camera=False)
    c = run._Call(_pc(), s, tmp_path, tmp_path / "out", 1, "auto", True, __import__("logging").getLogger("t"), None, None,
                  False)
    c.colmap, c.dbv, c.room = mapper, db, room
    c.work.mkdir(parents=True)
    # Pairs files as vop writes them; the scripted mapper marks every matched pair verified.
    c.match = lambda pairs, name: db.geo.update({p: 100 for p in pairs}) or mapper.matched.append(list(pairs))
    return c


def test_a_stalled_scene_is_relaxed_once_and_then_left_alone(tmp_path, monkeypatch):
    """The default floors never register x; the relaxed ones do not either. The loop matches
    pairs for x, relaxes the scene once when a round with pairs did not grow it, retries at most
    PATIENCE rounds, and never relaxes it again."""
    photos = ["a", "b", "c", "d", "x"]
    monkeypatch.setattr(rounds, "read_candidates", lambda _p: {"x": [(p, i) for i, p in enumerate("abcd")]})
    mapper = _Mapper(lambda comp, start: [_Model({"a", "b", "c", "d"})])
    db = _Db({("a", "b"): 200, ("b", "c"): 200, ("c", "d"): 200})
    call = _call(tmp_path, mapper, db)
    comp = scenes.Component(0, photos, models=[_Model({"a", "b", "c", "d"})])
    comp.default_model = comp.models[0]
    call.loop([comp], {n: i for i, n in enumerate(photos)})
    relaxed_rounds = [r["round"] for r in call.rounds for c in r["components"] if c["relaxed"]]
    assert relaxed_rounds == [2], call.rounds  # round 1 gave pairs and did not grow it
    assert comp.relaxed and comp.registered() == {"a", "b", "c", "d"}
    assert sum(1 for relaxed, _ in mapper.calls if relaxed) <= 2 * (1 + run.PATIENCE)
    assert len(call.rounds) < 6, "a scene that cannot grow stops the loop early"


def test_a_photo_a_relaxed_model_places_against_its_verified_pairs_is_left_out(tmp_path, monkeypatch):
    """A wrong pair in the scene: the relaxed mapper registers y (rightly) and the unrelated photo
    x on it, at a rotation its verified two-view geometries contradict by 40°. The check
    deregisters x and keeps the rest: y registers, x does not and the report says why, and
    relaxation is not retried."""
    photos = ["a", "b", "c", "x", "y"]
    monkeypatch.setattr(rounds, "read_candidates", lambda _p: {"x": [("b", 0), ("c", 1)], "y": [("c", 0)]})
    truth = {"a": np.eye(3), "b": _rot_z(10), "c": _rot_z(20), "y": _rot_z(25)}
    wrong = dict(truth, x=_rot_z(70))
    # Verified relative rotations (b's camera from a's): x's say it sits at 30°, not 70°.
    rel = {(p, q): truth.get(q, _rot_z(30)) @ truth.get(p, _rot_z(30)).T
           for p, q in [("a", "b"), ("b", "c"), ("a", "x"), ("b", "x"), ("c", "x"), ("c", "y"), ("b", "y")]}

    def script(comp, start):
        return [_Model(set(photos), wrong)] if comp.relaxed else [_Model({"a", "b", "c"}, truth)]

    mapper = _Mapper(script)
    db = _Db({("a", "b"): 200, ("b", "c"): 200, ("a", "x"): 20, ("b", "y"): 20}, rel)
    call = _call(tmp_path, mapper, db)
    comp = scenes.Component(0, photos, models=[_Model({"a", "b", "c"}, truth)])
    comp.default_model = comp.models[0]
    call.loop([comp], {n: i for i, n in enumerate(photos)})
    assert comp.registered() == {"a", "b", "c", "y"}
    assert list(comp.left_out) == ["x"] and "x's rotations disagree" in comp.left_out["x"]
    assert comp.relax_refused is None
    assert sum(1 for r in call.rounds for c in r["components"] if c["relaxed"]) == 1


def test_a_refused_relaxed_model_is_mapped_again_once_with_another_seed(tmp_path, monkeypatch):
    """The threaded mapper is random: the first relaxed model turns the default model's b by 30°
    and is refused; the next round maps again (another seed) and that model, which places y and
    leaves b where it was, is kept. A scene whose relaxed models keep failing is refused after
    PATIENCE of them and keeps its default model."""
    photos = ["a", "b", "c", "y"]
    monkeypatch.setattr(rounds, "read_candidates", lambda _p: {"y": [("c", 0), ("b", 1)]})
    truth = {"a": np.eye(3), "b": _rot_z(10), "c": _rot_z(20), "y": _rot_z(25)}
    rel = {(p, q): truth[q] @ truth[p].T for p, q in [("a", "b"), ("b", "c"), ("a", "c"), ("c", "y")]}
    turned = dict(truth, b=_rot_z(40))

    def run_with(good_after):
        relaxed_calls = []

        def script(comp, start):
            if not comp.relaxed:
                return [_Model({"a", "b", "c"}, truth)]
            relaxed_calls.append(1)
            return [_Model(set(photos), truth if len(relaxed_calls) > good_after else turned)]

        db = _Db({("a", "b"): 200, ("b", "c"): 200, ("c", "y"): 20}, rel)
        call = _call(tmp_path / str(good_after), _Mapper(script), db)
        comp = scenes.Component(0, photos, models=[_Model({"a", "b", "c"}, truth)])
        comp.default_model = comp.models[0]
        call.loop([comp], {n: i for i, n in enumerate(photos)})
        return comp

    comp = run_with(good_after=2)  # the relaxation round's two mappings turn b; the next do not
    assert comp.registered() == set(photos) and comp.relaxed and comp.refused == 1
    assert comp.relax_refused is None
    comp = run_with(good_after=10**6)  # every relaxed model turns b
    assert comp.registered() == {"a", "b", "c"} and not comp.relaxed and comp.refused == run.PATIENCE
    assert comp.relax_refused and comp.relax_refused.startswith("b, placed by the default model, turned")


def test_photos_added_later_never_remap_a_scene_from_scratch(tmp_path, monkeypatch):
    """Adding y to a scene whose model is kept: even relaxed, every mapping continues the model
    with its poses fixed; none starts from scratch (which would move the old poses)."""
    photos = ["a", "b", "c", "y"]
    monkeypatch.setattr(rounds, "read_candidates", lambda _p: {"y": [("c", 0), ("b", 1)]})
    mapper = _Mapper(lambda comp, start: [_Model({"a", "b", "c"})])
    call = _call(tmp_path, mapper, _Db({("a", "b"): 200, ("b", "c"): 200}))
    comp = scenes.Component(0, photos, models=[_Model({"a", "b", "c"})])
    comp.default_model = comp.models[0]
    call.loop([comp], {n: i for i, n in enumerate(photos)}, targets={"y"})
    assert any(relaxed for relaxed, _ in mapper.calls), "y stalled: the scene was relaxed"
    assert all(continued for _, continued in mapper.calls), mapper.calls
    assert all(mapper.fixed), mapper.fixed


def test_a_relaxed_model_that_moves_what_the_default_floors_placed_is_refused():
    """Relaxation may add photos, not turn those of the default model away from their verified
    pairs: a relaxed model that turns b by 30° against the default model's a and c, and against
    b's pairs, is refused whole, with the reason."""
    truth = {"a": np.eye(3), "b": _rot_z(10), "c": _rot_z(20)}
    rel = {(p, q): truth[q] @ truth[p].T for p, q in [("a", "b"), ("b", "c"), ("a", "c")]}
    moved = _Model(set(truth) | {"y"}, dict(truth, b=_rot_z(40), y=_rot_z(25)))
    kept, left, reason = relax.vet(moved, _Model(set(truth), truth), lambda m: rel)
    assert kept is None and reason and reason.startswith("b, placed by the default model, turned by 30.0°"), reason
    assert "disagrees with its verified pairs by 30.0° (was 0.0°" in reason
    # Turned towards its pairs (the default model had b wrong): the verified pairs decide, kept.
    wrong_default = _Model(set(truth), dict(truth, b=_rot_z(40)))
    assert relax.vet(_Model(set(truth) | {"y"}, dict(truth, y=_rot_z(25))), wrong_default, lambda m: rel)[2] is None
    # Turned by 25° and still 5° off its pairs, but 30° off before: closer to its pairs, kept.
    closer = _Model(set(truth) | {"y"}, dict(truth, b=_rot_z(15), y=_rot_z(25)))
    assert relax.vet(closer, wrong_default, lambda m: rel)[2] is None
    # Unmoved, the same model passes; the strict check holds every photo to its verified pairs.
    assert relax.vet(_Model(set(truth) | {"y"}, dict(truth, y=_rot_z(25))), _Model(set(truth), truth), lambda m: rel)[2] is None
    assert relax.check(moved, None, lambda m: rel).startswith("b's rotations disagree")
    # The same model with nothing trusted: b is left out, the rest kept.
    kept, left, reason = relax.vet(moved, None, lambda m: rel)
    assert reason is None and list(left) == ["b"] and {i.name for i in kept.images.values()} == {"a", "c", "y"}


def test_the_rotation_check_passes_a_consistent_model():
    truth = {"a": np.eye(3), "b": _rot_z(10), "c": _rot_z(20)}
    rel = {("a", "b"): truth["b"] @ truth["a"].T, ("b", "c"): truth["c"] @ truth["b"].T}
    assert relax.check(_Model(set(truth), truth), None, lambda m: rel) is None
    # Worse reprojection than the default model's: refused, with the numbers.
    worse = relax.check(_Model(set(truth), truth, reproj=1.5), _Model(set(truth), truth, reproj=0.8), lambda m: rel)
    assert worse and "reprojection error 1.50 px" in worse


# -- settings and state ----------------------------------------------------------------------------


def _pc():
    return pytest.importorskip("pycolmap")


def _check(**kw):
    base = dict(seed=0, matcher="colmap", mapper="incremental", relax="auto", max_features=8192, top_k=10, max_rounds=6,
                pairs_per_round=2, max_pairs_per_image=3.0, camera_model=None, single_camera=False,
                mapper_options=None, database=None, device="auto", threads=0, pairs_options={})
    return settings.check(_pc(), **{**base, **kw})


@pytest.mark.parametrize("kw, words", [
    ({"matcher": "exhaustive"}, "matcher must be one of"),
    ({"relax": "sometimes"}, "relax must be one of"),
    ({"mapper": "hierarchical"}, "mapper must be one of"),
    ({"max_rounds": -1}, "max_rounds must be an integer"),
    ({"camera_model": "PINHOLE_FISHEYE"}, "not a COLMAP camera model"),
    ({"mapper_options": {"mapper": {"init_min_num_inlier": 50}}}, "mapper.init_min_num_inlier=50 is not an option"),
    ({"mapper_options": {"random_seed": 3}}, "set by vop per scene"),
    ({"mapper_options": [1, 2]}, "a dict or a pycolmap options object"),
])
def test_every_wrong_keyword_is_a_vop_error_naming_it(kw, words):
    with pytest.raises(vop.VopError, match=words) as e:
        _check(**kw)
    assert e.value.code == 1


def test_mapper_options_come_as_a_dict_or_pycolmaps_object():
    pc = _pc()
    assert _check(mapper_options={"mapper.init_min_num_inliers": 50}).mapper_options == {"mapper.init_min_num_inliers": 50}
    opts = pc.IncrementalPipelineOptions()
    opts.mapper.init_min_tri_angle = 4.0
    opts.ba_refine_focal_length = False
    got = _check(mapper_options=opts).mapper_options
    assert got == {"mapper.init_min_tri_angle": 4.0, "ba_refine_focal_length": False}
    assert _check().fingerprint() != _check(mapper_options=opts).fingerprint()
    if not pc.has_cuda:
        with pytest.raises(vop.VopError, match="without CUDA"):
            _check(device="cuda")


def _photos(folder, names):
    folder.mkdir(parents=True, exist_ok=True)
    for n in names:
        (folder / n).parent.mkdir(parents=True, exist_ok=True)
        (folder / n).write_bytes(n.encode())
    return state.list_photos(folder)


def test_the_state_decides_same_add_or_refuse(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    photos = _photos(tmp_path / "img", ["a.jpg", "b.JPG", "sub/c.png", "notes.txt"])
    assert sorted(photos) == ["a.jpg", "b.JPG", "sub/c.png"]
    s = _check()
    assert state.plan(out, photos, s, False).kind == "fresh"
    record = {"format": state.FORMAT, "version": state.VERSION, "complete": False, "fingerprint": state.fingerprint(s, photos)}
    state.write_json(out / "reconstruct.json", record)
    assert state.plan(out, photos, s, False).kind == "fresh", "an interrupted call starts over"
    state.write_json(out / "reconstruct.json", {**record, "complete": True})
    assert state.plan(out, photos, s, False).kind == "same"
    more = _photos(tmp_path / "img", ["d.jpg"])
    p = state.plan(out, more, s, False)
    assert (p.kind, p.new) == ("add", ["d.jpg"])
    with pytest.raises(vop.VopError, match=r"other settings \(max_features: 8192 → 4096\)"):
        state.plan(out, photos, _check(max_features=4096), False)
    assert state.plan(out, photos, _check(max_features=4096), True).kind == "fresh"
    (tmp_path / "img" / "a.jpg").unlink()
    with pytest.raises(vop.VopError, match=r"1 removed \(first a.jpg\)"):
        state.plan(out, state.list_photos(tmp_path / "img"), s, False)
    (tmp_path / "empty").mkdir()
    with pytest.raises(vop.VopError, match="no photos"):
        state.list_photos(tmp_path / "empty")


def test_a_users_database_is_copied_whole_and_never_touched(tmp_path):
    """SQLite's backup API, read-only on the source: rows still in the WAL file are copied (a file
    copy misses them), and the user's files come back byte for byte."""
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
    database.copy_database(user, out / "database.db")
    got = sqlite3.connect(out / "database.db").execute("SELECT COUNT(*) FROM images").fetchone()[0]
    assert got == 5
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.name in before} == before
    con.close()
    with pytest.raises(vop.VopError, match="cannot read it"):
        (tmp_path / "junk.db").write_bytes(b"not a database at all" * 100)
        database.copy_database(tmp_path / "junk.db", out / "x.db")


def test_a_database_inside_the_output_is_refused_before_anything_is_written(tmp_path, fixtures):
    _pc()
    out = tmp_path / "out"
    out.mkdir()
    (out / "database.db").write_bytes(b"the user's")
    with pytest.raises(vop.VopError, match="outside the output folder"):
        vop.reconstruct(fixtures / "fountain", out, database=out / "database.db")
    with pytest.raises(vop.VopError, match="no reconstruct.json says vop made it"):
        vop.reconstruct(fixtures / "fountain", out)
    assert (out / "database.db").read_bytes() == b"the user's"
    assert sorted(p.name for p in out.iterdir()) == ["database.db"]


def test_an_interrupted_write_leaves_the_previous_model(tmp_path):
    output.publish(tmp_path, 0, _Model({"a", "b"}))

    class Broken(_Model):
        def write(self, path):
            Path(path, "names.txt").write_text("half")
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        output.publish(tmp_path, 0, Broken({"a", "b", "c"}))
    assert (tmp_path / "sparse" / "0" / "names.txt").read_text() == "a\nb"
    assert [p.name for p in (tmp_path / "sparse").iterdir()] == ["0"], "no temporary folder left behind"


# -- the tool, with pycolmap ---------------------------------------------------------------------------


def _geometries(db):
    con = sqlite3.connect(db)
    try:
        names = dict(con.execute("SELECT image_id, name FROM images"))
        return {tuple(sorted((names[pid // 2147483647], names[pid % 2147483647])))
                for (pid,) in con.execute("SELECT pair_id FROM two_view_geometries")}
    finally:
        con.close()


@pytest.mark.parametrize("matcher", ["colmap", "vop"])
def test_reconstruct_gives_one_model_per_scene_in_colmaps_layout(tmp_path, fixtures, matcher):
    pycolmap = _pc()
    out = tmp_path / "out"
    res = vop.reconstruct(fixtures / "fountain", out, seed=0, threads=1, matcher=matcher, max_features=2048)
    assert res.registered == 11 and list(res.scenes) == [0], res.rounds
    assert sorted(p.name for p in (out / "sparse").iterdir()) == ["0"]
    model = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    assert model.num_reg_images() == 11
    summary = json.loads((out / "reconstruct.json").read_text())
    assert (summary["format"], summary["version"], summary["complete"]) == ("vop-reconstruct", 2, True)
    photo = summary["photos"]["0005.jpg"]
    assert (photo["scene"], photo["model"], photo["run"]) == (0, "sparse/0", 1)
    assert photo["round"] is not None and 0.0 < photo["reprojection_error"] < 4.0
    # The per-photo errors agree with COLMAP's own mean over all observations.
    errs = [p["reprojection_error"] for p in summary["photos"].values()]
    assert abs(np.mean(errs) - model.compute_mean_reprojection_error()) < 0.25
    assert (out / "scenes.csv").read_text().splitlines()[:2] == ["image,scene", "0000.jpg,scene_0"]
    assert not (out / "vop").exists(), "the work folder is removed unless keep_work=True"
    assert set(vop.read_pairs(out / "pairs.txt")) == _geometries(out / "database.db")
    if matcher == "colmap":
        # The relaxed models' check on real evidence: the model agrees with its verified pairs
        # (decomposed with its own cameras); one photo turned by 10° is refused by name.
        evidence = database.Database(pycolmap, out / "database.db").relative_rotations
        assert relax.check(model, model, evidence) is None
        turned = pycolmap.Reconstruction(model)
        frame = turned.frames[turned.find_image_with_name("0005.jpg").frame_id]
        pose = frame.rig_from_world
        q = np.radians(5.0)
        frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(np.array([0, 0, np.sin(q), np.cos(q)])) * pose.rotation,
                                                pose.translation)
        reason = relax.check(turned, model, evidence)
        assert reason and reason.startswith("0005.jpg's rotations disagree") and "10.0°" in reason, reason
        # A camera refined to a focal length no lens has (a relaxed mapper on a thin graph does
        # that) is refused before its rotations are read, by the photo's name.
        bogus = pycolmap.Reconstruction(model)
        cam = bogus.cameras[bogus.find_image_with_name("0000.jpg").camera_id]
        cam.params = [-4.7e5, *list(cam.params)[1:]]
        reason = relax.check(bogus, model, evidence)
        assert reason and reason.startswith("0000.jpg's camera is degenerate") and "-470000 px" in reason, reason


def test_photos_added_later_register_with_only_their_own_pairs_and_a_rerun_does_nothing(tmp_path, fixtures, monkeypatch):
    """Seven photos first; four more put into the folder; the second call extracts and matches
    only them (every new pair involves one) and registers them into scene 0's model with the
    old poses kept. A stop while it writes leaves the first model whole, and a third call
    finishes the job; the fourth, with nothing changed, computes nothing."""
    pycolmap = _pc()
    images, out = tmp_path / "images", tmp_path / "out"
    images.mkdir()
    names = sorted(p.name for p in (fixtures / "fountain").iterdir())
    for n in names[:7]:
        shutil.copy(fixtures / "fountain" / n, images / n)
    first = vop.reconstruct(images, out, seed=0, threads=1, max_features=2048)
    assert first.registered == 7 and first.did == "fresh"
    pairs_before = _geometries(out / "database.db")
    poses_before = {img.name: img.cam_from_world().matrix() for img in first.scenes[0].images.values()}
    for n in names[7:]:
        shutil.copy(fixtures / "fountain" / n, images / n)

    real = output.publish

    def stop(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(output, "publish", stop)
    with pytest.raises(KeyboardInterrupt):
        vop.reconstruct(images, out, seed=0, threads=1, max_features=2048)
    assert pycolmap.Reconstruction(str(out / "sparse" / "0")).num_reg_images() == 7
    monkeypatch.setattr(output, "publish", real)

    added = vop.reconstruct(images, out, seed=0, threads=1, max_features=2048)
    assert added.did == "add" and added.registered == 11, added.rounds
    new_pairs = _geometries(out / "database.db") - pairs_before
    assert new_pairs and all(set(p) & set(names[7:]) for p in new_pairs), new_pairs
    after = {img.name: img.cam_from_world().matrix() for img in added.scenes[0].images.values()}
    assert all(np.allclose(after[n], poses_before[n]) for n in poses_before), "old poses were moved"
    summary = json.loads((out / "reconstruct.json").read_text())
    assert summary["runs"] == 2 and summary["photos"][names[-1]]["run"] == 2
    assert summary["photos"][names[0]]["run"] == 1

    kept = (out / "reconstruct.json").read_bytes()
    stamp = (out / "sparse" / "0" / "images.bin").stat().st_mtime_ns
    again = vop.reconstruct(images, out, seed=0, threads=1, max_features=2048)
    assert again.did == "same" and again.registered == 11 and again.rounds == []
    assert (out / "reconstruct.json").read_bytes() == kept
    assert (out / "sparse" / "0" / "images.bin").stat().st_mtime_ns == stamp
    with pytest.raises(vop.VopError, match="other settings"):
        vop.reconstruct(images, out, seed=1, threads=1, max_features=2048)


def test_a_users_database_comes_back_byte_identical(tmp_path, fixtures):
    pycolmap = _pc()
    user = tmp_path / "mine.db"
    opts = pycolmap.FeatureExtractionOptions()
    opts.sift.max_num_features = 2048
    opts.num_threads = 1
    pycolmap.extract_features(str(user), str(fixtures / "fountain"), extraction_options=opts, device=pycolmap.Device.cpu)
    before = user.read_bytes()
    res = vop.reconstruct(fixtures / "fountain", tmp_path / "out", seed=0, threads=1, database=user)
    assert res.registered == 11
    assert user.read_bytes() == before


def test_the_loop_registers_what_a_bare_forest_leaves_out(tmp_path, fixtures):
    """The spanning forest alone (no loops, no initial pair) of the forward-moving street: the
    mapper cannot hold every photo on it; the loop's rounds add pairs only for what is missing,
    never a pair twice, within the budget, and register the street with a model that passes the
    relaxed models' check."""
    _pc()
    images = tmp_path / "images"
    shutil.copytree(fixtures / "lund_forward", images)
    res = vop.reconstruct(images, tmp_path / "out", seed=0, threads=1, max_features=4096, keep_work=True,
                          select="verified", no_init_pair=True, extra=0)
    summary = json.loads((tmp_path / "out" / "reconstruct.json").read_text())
    assert res.rounds, f"the forest alone registered everything: {summary['scenes']}"
    first = res.rounds[0]["registered_before"]
    seen = {tuple(sorted(p)) for p in vop.read_pairs(tmp_path / "out" / "vop" / "pairs.txt")}
    for r in res.rounds:
        pairs = {tuple(p) for p in r["pairs"]}
        assert not pairs & seen, "a pair matched twice"
        seen |= pairs
    assert summary["matched_pairs"] <= summary["budget"]
    # The street holds together (12 of 12 here, one thread; before the relaxed mapping kept the
    # EXIF focal length, bundle adjustment drifted cameras to -205 px and the check refused it).
    assert res.registered >= 10 > first, res.rounds
    relaxed = [c["scene"] for r in res.rounds for c in r["components"] if c["relaxed"]]
    assert len(relaxed) == len(set(relaxed)), "a scene relaxed twice"
    # What the relaxed floors registered holds up against the verified pairs, every photo trusted.
    model = res.scenes[0]
    evidence = database.Database(_pc(), tmp_path / "out" / "database.db").relative_rotations
    assert relax.check(model, None, evidence) is None


def test_the_command_line_twin_explains_itself_and_refuses_bad_input(tmp_path):
    import subprocess
    import sys
    help_text = subprocess.run([sys.executable, "-m", "vop", "reconstruct", "--help"], capture_output=True,
                               text=True, check=True).stdout
    for flag in ("--matcher", "--mapper", "--relax", "--mapper-option", "--pairs-option", "--camera-model",
                 "--single-camera", "--device", "--overwrite", "--keep-work", "--keep-partial"):
        assert flag in help_text, flag
    bad = subprocess.run([sys.executable, "-m", "vop", "reconstruct", str(tmp_path / "nothing"), str(tmp_path / "out")],
                         capture_output=True, text=True)
    assert bad.returncode == 1 and "error:" in bad.stderr and "nothing" in bad.stderr, bad.stderr
    bad = subprocess.run([sys.executable, "-m", "vop", "reconstruct", str(tmp_path), str(tmp_path / "out"),
                          "--mapper-option", "mapper.no_such_option=3"], capture_output=True, text=True)
    assert bad.returncode == 1 and "mapper.no_such_option=3 is not an option" in bad.stderr, bad.stderr
