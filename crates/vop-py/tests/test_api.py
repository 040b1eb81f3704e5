"""The vop-sfm package against the CLI: same defaults, byte-identical outputs, numpy in and out."""

import pathlib

import numpy as np
import pytest
import vop
from conftest import cli


def test_pairs_is_the_cli_byte_for_byte(tmp_path, fixtures, vop_bin):
    images = fixtures / "sacre_coeur"
    r = vop.pairs(images, tmp_path / "py.txt", seed=2, report=tmp_path / "py.json", save_candidates=tmp_path / "c.txt")
    cli(vop_bin, "--seed", 2, "pairs", images, "--out", tmp_path / "cli.txt", "--report", tmp_path / "cli.json")
    assert (tmp_path / "py.txt").read_bytes() == (tmp_path / "cli.txt").read_bytes()
    assert (tmp_path / "py.json").read_bytes() == (tmp_path / "cli.json").read_bytes()
    assert isinstance(r.output, pathlib.Path) and r.pairs == vop.read_pairs(tmp_path / "cli.txt")
    names = {p.name for p in images.glob("*.jpg")}
    assert sorted(n for c in r.components for n in c) == sorted(names)
    assert r.stats["ransac_runs"] > 0 and r.report["format"] == "vop-report"
    # The report comes back as an object built from the run's outcome: the file's dict exactly.
    import json
    assert r.report == json.loads((tmp_path / "cli.json").read_text())
    # Scene labels for every photo: one set, one scene (or an outlier), as the report counts them.
    assert set(r.scenes) == names and set(r.scenes.values()) <= {"scene_0", None}
    assert r.report["scene_labels"]["outliers"] == sorted(n for n, s in r.scenes.items() if s is None)
    # A flag as a keyword changes the outcome the way the CLI flag does.
    hloc = vop.pairs(images, tmp_path / "hloc.txt", seed=2, format="hloc", select="candidates", top_k=3)
    assert len(hloc.pairs) == 3 * len(names)


def test_stages_with_arrays(tmp_path, fixtures, vop_bin):
    images = fixtures / "fountain"
    idx = vop.index(images, tmp_path / "i.vopi")
    emb = vop.load_index(idx)
    n = len(emb.names)
    assert emb.patches.shape[:2] == (n, 256) and emb.patches.dtype == np.float32
    assert emb.global_.shape[0] == n and emb.embedder["name"] == "builtin-bow"
    c = vop.retrieve(idx, tmp_path / "c.txt", top_k=4)
    cli(vop_bin, "retrieve", idx, "--out", tmp_path / "cli_c.txt", "--top-k", 4)
    assert (tmp_path / "c.txt").read_bytes() == (tmp_path / "cli_c.txt").read_bytes()
    assert len(c) == 4 * n and c.query.dtype == np.int64 and c.score.dtype == np.float32
    assert set(c.rank.tolist()) == {1, 2, 3, 4}
    # Scores fall with rank within every query.
    for q in range(n):
        s = c.score[c.query == q]
        assert np.all(np.diff(s) <= 0)
    g = vop.build_graph(tmp_path / "c.txt", images, tmp_path / "g.txt")
    assert g is not None and len(g.components) >= 1 and g.pairs
    # hloc-style pairs from an index are `vop retrieve`'s ranking.
    ov = vop.pairs_from_overlap(idx, tmp_path / "h.txt", num_matched=4)
    assert ov.name_pairs() == vop.read_pairs(tmp_path / "h.txt")
    assert ov.name_pairs() == c.name_pairs()


def test_the_planner_gives_the_in_process_pairs_reading_each_record_once(tmp_path, fixtures):
    images = fixtures / "fountain"
    direct = vop.pairs(images, tmp_path / "direct.txt", seed=1, save_candidates=tmp_path / "c.txt")
    (tmp_path / "v").mkdir()
    planner = vop.Planner(tmp_path / "c.txt", images, tmp_path / "kept.txt", verified=[tmp_path / "v"], seed=1)
    rounds, asked = 0, 0
    while isinstance(todo := planner.step(tmp_path / "plan.txt"), int):
        assert todo == len(vop.read_pairs(tmp_path / "plan.txt")) > 0
        assert planner.records == asked, "every record read, each once"
        vop.verify(tmp_path / "c.txt", images, tmp_path / "plan.txt", tmp_path / "v" / f"r{rounds}.jsonl", seed=1)
        rounds, asked = rounds + 1, asked + todo
        assert rounds < 40
    assert not isinstance(todo, int) and rounds >= 2
    assert todo.pairs == direct.pairs and todo.components == direct.components
    assert (tmp_path / "kept.txt").read_bytes() == (tmp_path / "direct.txt").read_bytes()
    with pytest.raises(vop.VopError, match="finished"):
        planner.step(tmp_path / "plan.txt")


def test_own_embeddings_as_arrays_rank_the_planted_overlap_first(tmp_path):
    # Six "images" whose patches are random unit vectors; image k+1 shares half of image k's
    # patches (overlap), so each image's best candidate is a neighbour in the chain. Random
    # vectors are near-orthogonal, so the median-similarity ε would be 0: give the threshold.
    rng = np.random.default_rng(0)
    n, d = 6, 32
    patches = rng.normal(size=(n, 256, d)).astype(np.float32)
    for k in range(n - 1):
        patches[k + 1, :128] = patches[k, 128:] + 0.01 * rng.normal(size=(128, d))
    patches /= np.linalg.norm(patches, axis=2, keepdims=True)
    glob = patches.mean(axis=1)
    names = [f"img{k}.jpg" for k in range(n)]
    c = vop.pairs_from_overlap({"names": names, "patches": patches, "global": glob}, tmp_path / "p.txt", 2, prefilter=0, epsilon=0.8)
    best = {c.names[q]: c.names[d] for q, d, r in zip(c.query, c.db, c.rank) if r == 1}
    for k in range(n):
        assert abs(int(best[f"img{k}.jpg"][3]) - k) == 1, best
    assert len(vop.read_pairs(tmp_path / "p.txt")) == 2 * n
    # Bad arrays are a VopError with the reason, not a crash.
    with pytest.raises(vop.VopError, match="256"):
        vop.pairs_from_overlap({"names": names, "patches": patches[:, :100], "global": glob}, tmp_path / "x.txt")
    with pytest.raises(vop.VopError, match='unknown option "bogus"'):
        vop.pairs_from_overlap({"names": names, "patches": patches, "global": glob}, tmp_path / "x.txt", bogus=1)


def test_errors_are_one_line_exceptions_with_the_cli_code(tmp_path, fixtures):
    with pytest.raises(vop.VopError) as e:
        vop.pairs(tmp_path / "missing", tmp_path / "p.txt")
    assert e.value.code == 1 and "missing" in str(e.value) and "\n" not in str(e.value)
    bad = tmp_path / "bad.txt"
    bad.write_text("only-one-name\n")
    with pytest.raises(vop.VopError) as e:
        vop.build_graph(bad, fixtures / "fountain", tmp_path / "g.txt")
    assert e.value.code == 1 and "bad.txt" in str(e.value)
    # A keyword no flag has is refused with code 1, not dropped; False is a value.
    with pytest.raises(vop.VopError, match='unknown option "min_inlier"') as e:
        vop.pairs(fixtures / "fountain", tmp_path / "p.txt", min_inlier=30)
    assert e.value.code == 1
    with pytest.raises(vop.VopError, match="gps"):
        vop.pairs(fixtures / "fountain", tmp_path / "p.txt", gps="sometimes")


def test_long_calls_release_the_gil(tmp_path, fixtures):
    import threading
    import time

    ticks = []
    stop = threading.Event()

    def tick():
        while not stop.is_set():
            ticks.append(time.monotonic())
            time.sleep(0.01)

    t = threading.Thread(target=tick)
    t.start()
    time.sleep(0.05)
    before = len(ticks)
    vop.index(fixtures / "fountain", tmp_path / "i.vopi", threads=1)
    during = len(ticks) - before
    stop.set()
    t.join()
    # A count, not a clock: with the GIL held for the whole call (11 photos embedded on one
    # thread) the ticker could add at most the one tick it was on when the call began.
    assert during > 3, during


def test_calls_take_threads_logger_progress_and_keep_the_callers_order(tmp_path, fixtures, vop_bin):
    import logging

    images = fixtures / "fountain"
    # A tqdm-like factory sees every stage with its length and its steps.
    stages = []

    class Bar:
        def __init__(self, total, desc):
            self.total, self.desc, self.n, self.closed = total, desc, 0, False
            stages.append(self)

        def update(self, n):
            self.n += n

        def close(self):
            self.closed = True

    records = []

    class Keep(logging.Handler):
        def emit(self, record):
            records.append((record.levelname, record.getMessage()))

    log = logging.getLogger("vop.test")
    log.setLevel(logging.INFO)
    log.addHandler(Keep())
    r = vop.pairs(images, tmp_path / "p.txt", seed=1, threads=1, logger=log, progress=Bar)
    names = [s.desc for s in stages]
    assert {"embed", "retrieve", "ransac"} <= set(names), names
    embed = next(s for s in stages if s.desc == "embed")
    assert embed.total == 11 and embed.n == 11 and all(s.closed for s in stages)
    assert any(level == "INFO" for level, _ in records), records
    cli(vop_bin, "--seed", 1, "pairs", images, "--out", tmp_path / "cli.txt")
    assert (tmp_path / "p.txt").read_bytes() == (tmp_path / "cli.txt").read_bytes()
    # Arrays keep the caller's name order; candidates save with their scores and read back.
    rng = np.random.default_rng(1)
    n, d = 5, 16
    patches = rng.normal(size=(n, 256, d)).astype(np.float32)
    patches /= np.linalg.norm(patches, axis=2, keepdims=True)
    names = ["z.jpg", "b.jpg", "y.jpg", "a.jpg", "m.jpg"]
    c = vop.pairs_from_overlap({"names": names, "patches": patches, "global": patches.mean(axis=1)},
                               tmp_path / "o.txt", 2, prefilter=0, epsilon=0.2, threads=1)
    assert c.names == names and list(dict.fromkeys(c.query.tolist())) == list(range(n))
    back = vop.load_candidates(c.save(tmp_path / "c.txt"))
    assert back.names == names and back.name_pairs() == c.name_pairs()
    assert np.array_equal(back.score, c.score) and np.array_equal(back.rank, c.rank)


def test_ctrl_c_stops_a_long_call_and_writes_nothing(tmp_path, fixtures):
    import os
    import signal

    out = tmp_path / "i.vopi"
    embedded, after = [], []

    class CtrlC:
        """Ctrl-C once the first photo's features are extracted (the vocabulary stage, seconds of
        work still ahead): mid-call however fast the machine. A timer of 0.5 s fired after the
        whole call on a fast one; a signal at the first *embedded* photo raced the call's end (the
        embedding from extracted features takes milliseconds, and the call watches for Ctrl-C
        every 50 ms), and lost once in a loaded CI run."""

        def __init__(self, total, desc):
            self.desc = desc

        def update(self, n):
            if self.desc == "vocabulary" and embedded:
                after.append(n)
            if self.desc == "vocabulary" and not embedded:
                embedded.append(n)
                os.kill(os.getpid(), signal.SIGINT)

        def close(self):
            pass

    with pytest.raises(KeyboardInterrupt):
        vop.index(fixtures / "sacre_coeur", out, threads=1, checkpoint_every=1, progress=CtrlC)
        # What a call that ignored the signal would reach: the interrupt arriving here fails.
        pytest.fail("vop.index finished after Ctrl-C")
    assert embedded, "the call never reached its vocabulary stage"
    assert not out.exists()
    # A count, not a clock: the call sees the signal within 50 ms and stops within the photo it
    # was on, so at most two more of the ten report progress after the one that raised it.
    assert len(after) <= 2, after


def test_damaged_hloc_files_are_one_line_errors_naming_them(tmp_path):
    """hloc's h5 inputs are read by h5py, not by a vop reader: seeded truncations and bit flips of a
    valid global-descriptor file, and a file declaring a huge dataset it does not store, each give
    a result or one VopError line naming the file — never another exception, never a huge read."""
    h5py = pytest.importorskip("h5py")
    rng = np.random.default_rng(5)
    good = tmp_path / "global.h5"
    with h5py.File(good, "w") as f:
        for i in range(4):
            # No timestamps: the same bytes, so the same variants, on every run.
            f.create_group(f"img{i}.jpg").create_dataset("global_descriptor", data=rng.random(8, np.float32),
                                                         track_times=False)
    raw = good.read_bytes()
    # 1 000 generated inputs, as for the Rust readers' fuzz targets (crates/vop-fuzz).
    variants = [raw[:k] for k in sorted(rng.integers(8, len(raw), 200))]
    for k in rng.integers(0, len(raw), 800):
        flipped = bytearray(raw)
        flipped[k] ^= 1 << int(rng.integers(8))
        variants.append(bytes(flipped))
    outcomes = {"ok": 0, "refused": 0}
    for i, v in enumerate(variants):
        p = tmp_path / f"bad{i}.h5"
        p.write_bytes(v)
        try:
            vop.pairs_from_overlap(p, tmp_path / f"pairs{i}.txt", 2)
            outcomes["ok"] += 1
        except vop.VopError as e:
            assert str(p) in str(e) and "\n" not in str(e), str(e)
            outcomes["refused"] += 1
    assert outcomes["refused"] >= 150, outcomes  # most truncations at least
    huge = tmp_path / "huge.h5"
    with h5py.File(huge, "w") as f:
        for i in range(2):
            f.create_group(f"img{i}.jpg").create_dataset("global_descriptor", shape=(1 << 31,),
                                                         dtype=np.float32, chunks=(1024,))
    with pytest.raises(vop.VopError, match="declares"):
        vop.pairs_from_overlap(huge, tmp_path / "huge.txt", 1)


def test_hloc_files_in_and_out(tmp_path, fixtures):
    """hloc's global-descriptor and local-feature files, written here the way hloc writes them
    (COLMAP's SIFT from pycolmap as the local features), ranked, verified by vop's builder, and
    written back as hloc's matches file."""
    h5py = pytest.importorskip("h5py")
    import pycolmap
    import sqlite3

    images = fixtures / "fountain"
    db = tmp_path / "sift.db"
    opts = pycolmap.FeatureExtractionOptions()
    opts.num_threads = 1
    opts.sift.max_num_features = 2048
    pycolmap.extract_features(str(db), str(images), extraction_options=opts)
    con = sqlite3.connect(db)
    names = {i: n for i, n in con.execute("SELECT image_id, name FROM images")}
    sizes = {c: (w, h) for c, w, h in con.execute("SELECT camera_id, width, height FROM cameras")}
    cam = {i: c for i, c in con.execute("SELECT image_id, camera_id FROM images")}
    feats = tmp_path / "feats-sift.h5"
    with h5py.File(feats, "w") as f:
        for i, r, c, blob in con.execute("SELECT image_id, rows, cols, data FROM keypoints"):
            kp = np.frombuffer(blob, np.float32).reshape(r, c)
            d = next(con.execute("SELECT data FROM descriptors WHERE image_id = ?", (i,)))[0]
            desc = np.frombuffer(d, np.uint8).reshape(r, 128).astype(np.float32)
            g = f.create_group(names[i])
            g.create_dataset("keypoints", data=kp[:, :2] - 0.5)  # hloc: top-left pixel centre at 0
            g.create_dataset("descriptors", data=(desc / 512.0).T)  # D × N
            g.create_dataset("scores", data=np.linalg.norm(kp[:, 2:4], axis=1) if c >= 4 else kp[:, 2])
            g.create_dataset("image_size", data=np.array(sizes[cam[i]]))
    con.close()
    idx = vop.index(images, tmp_path / "i.vopi")
    emb = vop.load_index(idx)
    glob = tmp_path / "global-feats.h5"
    with h5py.File(glob, "w") as f:
        for n, g in zip(emb.names, emb.global_):
            f.create_group(n).create_dataset("global_descriptor", data=g / np.linalg.norm(g))
    # Global descriptors alone: hloc's ranking.
    only = vop.pairs_from_overlap(glob, tmp_path / "retrieval.txt", 3)
    assert len(vop.read_pairs(tmp_path / "retrieval.txt")) == 3 * 11 and sorted(only.names) == sorted(emb.names)
    # With local features: vop's builder verifies and keeps what joins components (and loops).
    matches = tmp_path / "matches.h5"
    c = vop.pairs_from_overlap(glob, tmp_path / "pairs.txt", 5, features=feats, matches=matches, format="colmap")
    kept = vop.read_pairs(tmp_path / "pairs.txt")
    assert 10 <= len(kept) < 5 * 11, len(kept)
    parent = {n: n for n in c.names}

    def find(n):
        while parent[n] != n:
            n = parent[n]
        return n

    with h5py.File(feats, "r") as ff, h5py.File(matches, "r") as fm:
        for a, b in kept:
            key = f"{a}/{b}" if f"{a}/{b}" in fm else f"{b}/{a}"
            first, second = key.split("/")
            m0, s0 = fm[key]["matches0"][()], fm[key]["matching_scores0"][()]
            assert m0.dtype == np.int16 and s0.dtype == np.float16
            assert len(m0) == len(ff[first]["keypoints"])
            valid = m0[m0 > -1]
            assert len(valid) > 15 and valid.max() < len(ff[second]["keypoints"])
            parent[find(a)] = find(b)
    assert len({find(n) for n in c.names}) == 1, "the fountain is one scene"
    # Descriptors vop cannot match are refused with the reason.
    bad = tmp_path / "feats-256.h5"
    with h5py.File(bad, "w") as f:
        for n in c.names:
            g = f.create_group(n)
            g.create_dataset("keypoints", data=np.zeros((4, 2), np.float32))
            g.create_dataset("descriptors", data=np.zeros((256, 4), np.float32))
            g.create_dataset("image_size", data=np.array([640, 480]))
    with pytest.raises(vop.VopError, match="128"):
        vop.pairs_from_overlap(glob, tmp_path / "x.txt", 5, features=bad)


def test_rerun_keyword_in_the_default_wheel_is_refused_before_any_work(tmp_path, fixtures):
    """The default wheel is built without rerun (the SDK makes the extension several times larger:
    docs/python.md); the recording code is vop-pipeline's, tested through the CLI in the Rust suite
    and tests/e2e/rerun_recording.py. Here: asking for it fails at once, naming the feature, and
    writes nothing — the progress callback never sees a photo embedded."""
    stages = []

    class Seen:
        def __init__(self, total, desc):
            stages.append(desc)

        def update(self, n):
            pass

        def close(self):
            pass

    out = tmp_path / "p.txt"
    with pytest.raises(vop.VopError, match="rerun"):
        vop.pairs(fixtures / "fountain", out, rerun=tmp_path / "g.rrd", progress=Seen)
    assert not out.exists() and not (tmp_path / "g.rrd").exists()
    assert "embed" not in stages, stages


def test_python_signatures_repeat_the_rust_defaults():
    # A default a Python signature writes again (top_k=10, embedder="bow") must be the one the
    # Rust Default impls give (which the CLI's flags are checked against in vop-pipeline).
    import inspect

    import vop.ray
    from vop import _native

    settings = {k: v for stage in _native.DEFAULTS.values() for k, v in stage.items()}
    assert settings["top_k"] == 10 and settings["embedder"] == "bow"
    # Deliberately different: pairs_from_overlap writes hloc's convention, as hloc's own tool.
    own = {("pairs_from_overlap", "format"): "hloc"}
    alias = {"num_matched": "top_k"}
    checked = 0
    for f in (vop.pairs, vop.index, vop.retrieve, vop.build_graph, vop.verify, vop.pairs_from_overlap,
              vop.ray.pairs, vop.reconstruct):
        for name, p in inspect.signature(f).parameters.items():
            key = alias.get(name, name)
            if p.default is inspect.Parameter.empty or p.default is None or key not in settings:
                continue
            if (f.__name__, name) in own:
                assert p.default == own[(f.__name__, name)]
                continue
            assert p.default == settings[key], f"{f.__module__}.{f.__name__}({name}={p.default!r}): Rust says {settings[key]!r}"
            checked += 1
    assert checked >= 6


def test_numpy_scalars_are_keyword_values(tmp_path, fixtures):
    # Keywords cross into Rust as values, not JSON text: numpy's scalars are numbers there.
    images = fixtures / "sacre_coeur"
    idx = tmp_path / "i.vopi"
    vop.index(images, idx, seed=0)
    c = vop.retrieve(idx, top_k=np.int64(3))
    assert set(np.bincount(c.query.astype(np.int64)).tolist()) <= {3}
    with pytest.raises(vop.VopError, match="top_k"):
        vop.retrieve(idx, top_k=np.float32(2.5))
