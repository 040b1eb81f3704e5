"""vop.ray on a local Ray cluster (2 CPUs on this machine): the same pairs as the single-process
run, and a run that loses a worker process mid-way still finishes with them."""

import os
import signal
import threading
import time

import pytest
import vop

ray = pytest.importorskip("ray")
import vop.ray  # noqa: E402  (after the skip: ray is an optional dependency)


@pytest.fixture(scope="module")
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def single(tmp_path_factory, fixtures):
    out = tmp_path_factory.mktemp("single") / "pairs.txt"
    vop.pairs(fixtures / "fountain", out, seed=5)
    return out.read_bytes()


def test_ray_pairs_equal_the_single_process_run(cluster, single, tmp_path, fixtures):
    r = vop.ray.pairs(fixtures / "fountain", tmp_path / "pairs.txt", workdir=tmp_path / "work", seed=5, shards=2)
    assert (tmp_path / "pairs.txt").read_bytes() == single
    done = {f.name.split(".")[0] for f in (tmp_path / "work" / "tasks").glob("*.done")}
    assert {"vocab", "index-0", "index-1", "features-0", "retrieve-1", "merge-index"} <= done
    assert any(d.startswith("verify-") for d in done), "the builder's rounds ran as tasks"
    assert r.components and r.stats["ransac_runs"] > 0


def test_positions_are_read_once_and_give_the_single_process_pairs(cluster, tmp_path, fixtures):
    # The drones' EXIF GPS makes spatial candidates: one task reads them, every round reads its file.
    single = tmp_path / "single.txt"
    vop.pairs(fixtures / "drone_gps", single, seed=2)
    work = tmp_path / "work"
    vop.ray.pairs(fixtures / "drone_gps", tmp_path / "pairs.txt", workdir=work, seed=2, shards=2,
                  report=tmp_path / "r.json")
    assert (tmp_path / "pairs.txt").read_bytes() == single.read_bytes()
    assert [f.name.split(".")[0] for f in (work / "tasks").glob("positions.*.done")] == ["positions"]
    files = list(work.glob("positions_*.json"))
    assert len(files) == 1
    import json
    photos = json.loads(files[0].read_text())["photos"]
    assert len(photos) == 4 and all(p["source"] == "exif" for p in photos)
    assert "spatial" in json.loads((tmp_path / "r.json").read_text()), "positions were used"


def test_a_killed_worker_is_retried_and_the_run_finishes(cluster, single, tmp_path, fixtures):
    tasks = tmp_path / "work" / "tasks"
    killed = {}

    def killer():
        # Kill the first index shard's worker process as soon as it has started.
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not killed:
            for f in tasks.glob("index-*.started") if tasks.exists() else []:
                name, pid = f.name.split(".")[:2]
                os.kill(int(pid), signal.SIGKILL)
                killed[name] = int(pid)
                return
            time.sleep(0.02)

    t = threading.Thread(target=killer)
    t.start()
    vop.ray.pairs(fixtures / "fountain", tmp_path / "pairs.txt", workdir=tmp_path / "work", seed=5, shards=2)
    t.join()
    assert killed, "no index task was seen running"
    (name, pid), = killed.items()
    assert not (tasks / f"{name}.{pid}.done").exists(), "the killed attempt did not finish"
    retried = [f for f in tasks.glob(f"{name}.*.done")]
    assert retried and all(int(f.name.split(".")[1]) != pid for f in retried), "Ray ran the task again elsewhere"
    assert (tmp_path / "pairs.txt").read_bytes() == single


def test_a_task_error_arrives_as_vop_error_naming_the_task(cluster, tmp_path, fixtures):
    # top_k 0 is refused inside the retrieval tasks, not by the driver.
    with pytest.raises(vop.VopError) as e:
        vop.ray.pairs(fixtures / "fountain", tmp_path / "pairs.txt", workdir=tmp_path / "work", seed=5,
                      shards=2, retrieve_options={"top_k": 0})
    assert type(e.value) is vop.VopError and e.value.code == 1
    assert "task retrieve-" in str(e.value) and "top-k" in str(e.value)
    assert not (tmp_path / "pairs.txt").exists()


def test_vop_error_pickles_as_itself():
    import pickle
    err = vop.VopError("x.jpg: truncated")
    err.code = 1
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is vop.VopError and back.code == 1 and back.args == ("x.jpg: truncated",)


# A second driver on the test's cluster: killing it loses only the driver (Ray cancels its tasks).
DRIVER = """
import sys, ray, vop.ray
ray.init(address=sys.argv[4], log_to_driver=False, configure_logging=False)
vop.ray.pairs(sys.argv[1], sys.argv[2], workdir=sys.argv[3], seed=5, shards=2)
"""


def test_a_killed_driver_resumes_where_it_stopped(cluster, single, tmp_path, fixtures):
    import subprocess
    import sys

    work, out = tmp_path / "work", tmp_path / "pairs.txt"
    address = ray.get_runtime_context().gcs_address
    p = subprocess.Popen([sys.executable, "-c", DRIVER, str(fixtures / "fountain"), str(out), str(work), address])
    ok = work / "tasks" / "merge-index.ok"
    deadline = time.monotonic() + 300
    while not ok.exists() and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    p.kill()
    p.wait()
    assert ok.exists(), "the first driver did not get as far as the merged index"
    before = {f.name for f in (work / "tasks").glob("*.done")}
    assert not out.exists()
    vop.ray.pairs(fixtures / "fountain", out, workdir=work, seed=5, shards=2)
    assert out.read_bytes() == single
    # Nothing the first driver finished ran again.
    done_names = lambda: [f.name.split(".")[0] for f in (work / "tasks").glob("*.done")]  # noqa: E731
    for name in {n.split(".")[0] for n in before}:
        assert done_names().count(name) == 1, f"{name} ran again"
