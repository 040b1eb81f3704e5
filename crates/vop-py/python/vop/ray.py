"""vop on a Ray cluster: every stage as Ray tasks, files on shared storage.

    import ray, vop.ray
    ray.init()                                   # or ray.init(address="auto") on a cluster
    result = vop.ray.pairs("/shared/images", "/shared/pairs.txt", workdir="/shared/vop-work")

The stages are the engine-agnostic ones of the CLI (docs/scale.md), each task one ``vop`` request:
``vop vocab`` once → ``vop index --shard i/n`` and ``vop features --shard i/n`` in parallel →
``vop merge`` → ``vop retrieve --queries i/n`` → ``vop merge`` → builder rounds: the driver's :class:`vop.Planner` (``vop graph --verified … --plan
…`` kept between rounds: no image work, each record read once) lists the pairs a round needs and
the tasks ``vop verify --shard i/m`` verify them, until nothing is missing. Every task writes one file atomically and is
deterministic, so a task that Ray retries after its worker died (``max_retries``) writes the same
bytes, and the pairs are exactly those of :func:`vop.pairs` with the same seed.

``workdir`` must be visible to every node under the same path (NFS, a cluster file system), as
must ``image_dir``; every node needs the ``vop-sfm`` package (give ``runtime_env`` to have Ray
install it). Each task records ``workdir/tasks/<task>.<pid>.started`` and ``.done``, so you can see
what ran where and what was retried, and ``<task>.ok`` holding a fingerprint of its request once
its outputs are written: a rerun of the driver (after it died, or after a failed task) skips every
task whose request is unchanged and done, so it resumes where it stopped and ends with the same
pairs. A task that fails with a :class:`vop.VopError` cancels the others and the error reaches the
caller as a ``VopError`` naming the task, with the task's exit ``code``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Optional

from .api import PairsResult, Planner, VopError, _call

__all__ = ["pairs"]

log = logging.getLogger("vop.ray")


def _fingerprint(command: str, request: Mapping[str, Any], seed: int) -> str:
    """What a task's output depends on: its request and its seed. A verification's plan is in its
    request through its output's name, which carries the plan's hash."""
    return hashlib.blake2b(json.dumps([command, request, seed], sort_keys=True, default=str).encode(),
                           digest_size=12).hexdigest()


def _task(name: str, tasks_dir: str, command: str, request: dict, seed: int, threads: int, fingerprint: str) -> str:
    """One vop request in a Ray worker, with start/done markers and, last, the resume marker."""
    pid = os.getpid()
    base = os.path.join(tasks_dir, f"{name}.{pid}")
    with open(base + ".started", "w") as f:
        f.write(f"{time.time()}\n")
    _call(command, request, seed=seed, threads=threads)
    with open(base + ".done", "w") as f:
        f.write(f"{time.time()}\n")
    ok = os.path.join(tasks_dir, f"{name}.ok")
    with open(ok + ".tmp", "w") as f:
        f.write(fingerprint + "\n")
    os.replace(ok + ".tmp", ok)
    return name


def pairs(
    image_dir: os.PathLike | str,
    output: os.PathLike | str,
    *,
    workdir: os.PathLike | str,
    shards: Optional[int] = None,
    verify_tasks: Optional[int] = None,
    seed: int = 0,
    top_k: int = 10,
    embedder: str = "bow",
    index_options: Optional[Mapping[str, Any]] = None,
    retrieve_options: Optional[Mapping[str, Any]] = None,
    graph_options: Optional[Mapping[str, Any]] = None,
    verify_options: Optional[Mapping[str, Any]] = None,
    report: Optional[os.PathLike | str] = None,
    max_retries: int = 3,
    threads_per_task: int = 1,
    memory: Optional[int] = None,
    runtime_env: Optional[Mapping[str, Any]] = None,
    window: Optional[int] = None,
    progress: Optional[Callable[..., Any]] = None,
) -> PairsResult:
    """Images → verified pairs file, every stage as Ray tasks (see the module documentation).

    ``shards``: index, feature and retrieval slices (default: the cluster's CPUs);
    ``verify_tasks``: tasks per builder round (default: as many); ``*_options``: flags of
    ``vop index``, ``vop retrieve``, ``vop graph`` and the verifier (``vop verify`` and ``vop
    graph`` both) as keywords, e.g. ``graph_options={"min_inliers": 30}``. ``threads_per_task``
    is each task's ``--threads`` and ``num_cpus``, ``memory`` its Ray memory reservation in bytes,
    ``runtime_env`` Ray's (e.g. ``{"pip": ["vop-sfm"]}``) for every task; ``window`` the builder's
    ``--window`` (edges a round may verify at once; the pairs are the same for any value), by
    default twice the number of photos (at least 256): a builder pass then fits in about one round,
    so the rounds do not grow with the collection (docs/scale.md). Each stage logs a line per finished task to the ``vop.ray`` logger and
    drives ``progress`` (a tqdm-compatible factory) when given."""
    import ray

    if not ray.is_initialized():
        ray.init()
    work = Path(workdir).resolve()
    images = os.fspath(Path(image_dir).resolve())
    for sub in ("tasks", "index", "candidates", "verified", "plans", "features"):
        (work / sub).mkdir(parents=True, exist_ok=True)
    tasks_dir = os.fspath(work / "tasks")
    cpus = int(ray.cluster_resources().get("CPU", 1))
    n = shards or max(1, cpus // threads_per_task)
    m = verify_tasks or n
    options: dict = {"num_cpus": threads_per_task, "max_retries": max_retries}
    if memory is not None:
        options["memory"] = int(memory)
    if runtime_env is not None:
        options["runtime_env"] = dict(runtime_env)
    remote = ray.remote(**options)(_task)
    verifier = dict(verify_options or {})
    cache = os.fspath(work / "features")

    def task(name: str, command: str, request: dict):
        """A submitted task, or None when a done task with the same request already wrote it."""
        fp = _fingerprint(command, request, seed)
        ok = Path(tasks_dir) / f"{name}.ok"
        if ok.exists() and ok.read_text().strip() == fp:
            return (name, None)
        return (name, remote.remote(name, tasks_dir, command, request, seed, threads_per_task, fp))

    def wait(tasks: list, stage: str) -> None:
        """Waits for a stage's tasks, a log line each; the first failure cancels the others and
        is raised as a VopError naming its task."""
        skipped = [n for n, r in tasks if r is None]
        pending = {r: n for n, r in tasks if r is not None}
        total, done = len(tasks), len(skipped)
        bar = progress(total=total, desc=stage) if progress else None
        if bar and done:
            bar.update(done)
        if skipped:
            log.info("vop.ray: %s: %d of %d tasks already done, skipped", stage, len(skipped), total)
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                name = pending.pop(ready[0])
                try:
                    ray.get(ready[0])
                except Exception as e:  # noqa: BLE001 - re-raised as VopError below
                    for r in pending:
                        ray.cancel(r, force=True)
                    cause = e.cause if getattr(e, "cause", None) is not None else e
                    code = getattr(cause, "code", 2)
                    message = cause.args[0] if isinstance(cause, VopError) and cause.args else str(cause)
                    err = VopError(f"task {name}: {message}")
                    err.code = code
                    raise err from e
                done += 1
                if bar:
                    bar.update(1)
                log.info("vop.ray: %s: %s done (%d/%d)", stage, name, done, total)
        finally:
            if bar:
                bar.close()

    # 1. The vocabulary, once (bag-of-words only).
    index_request = {"embedder": embedder, **(index_options or {})}
    if embedder == "bow":
        vocab = os.fspath(work / "vocab.json")
        wait([task("vocab", "vocab", {"image_dir": images, "out": vocab})], "vocabulary")
        index_request["vocab"] = vocab
    # 2. Index shards and the verifier's features, in parallel.
    shard_files = [os.fspath(work / "index" / f"shard_{i}_of_{n}.vopi") for i in range(n)]
    refs = [
        task(f"index-{i}", "index", {**index_request, "image_dir": images, "out": shard_files[i], "shard": [i, n]})
        for i in range(n)
    ]
    if "colmap_db" not in verifier:
        refs += [
            task(f"features-{i}", "features", {**verifier, "image_dir": images, "shard": [i, n], "feature_cache": cache})
            for i in range(n)
        ]
    wait(refs, "index and features")
    index_file = os.fspath(work / "index.vopi")
    wait([task("merge-index", "merge", {"shards": shard_files, "out": index_file})], "merge index")
    # 3. Retrieval in query slices against the whole index.
    retrieve_request = {"top_k": top_k, **(retrieve_options or {})}
    slices = [os.fspath(work / "candidates" / f"slice_{i}_of_{n}.txt") for i in range(n)]
    wait([
        task(f"retrieve-{i}", "retrieve", {**retrieve_request, "index": index_file, "out": slices[i], "queries": [i, n]})
        for i in range(n)
    ], "retrieve")
    candidates = os.fspath(work / "candidates.txt")
    wait([task("merge-candidates", "merge", {"shards": slices, "out": candidates})], "merge candidates")
    # 4. Builder rounds: the driver plans (no image work), the tasks verify.
    # One round per window: a wide window means few rounds (each a set of tasks to start, each
    # loading its photos' features) at the price of some speculative RANSACs. The pairs do not
    # depend on it.
    graph_flags = dict(graph_options or {})
    if window is None:
        photos = sum(1 for line in open(candidates) if line.startswith("# image "))
        window = max(256, 2 * photos)
    graph_flags.setdefault("window", window)
    # Photo positions read once (one task), not by every planning round: the rounds read this file.
    if graph_flags.get("gps", "auto") != "off" and "positions" not in graph_flags:
        tag = hashlib.blake2b(Path(candidates).read_bytes(), digest_size=6).hexdigest()
        positions = os.fspath(work / f"positions_{tag}.json")
        request = {"candidates": candidates, "images": images, "out": positions}
        if graph_flags.get("pose_prior") is not None:
            request["pose_prior"] = graph_flags["pose_prior"]
        wait([task("positions", "positions", request)], "positions")
        graph_flags["positions"] = positions
    verified = work / "verified"
    # One planner for every round: it reads each verified file once and keeps the builder's state,
    # so a round costs the builder's work in it (a restarted driver's planner reads what is there).
    planner = Planner(candidates, images, output, verified=[verified], seed=seed, report=report, **graph_flags)
    for round_no in range(10_000):
        plan = work / "plans" / f"round_{round_no}.txt"
        todo = planner.step(plan)
        if not isinstance(todo, int):
            return todo
        parts = min(m, todo)
        # Named by the plan's content: a rerun that plans the same pairs finds these outputs.
        tag = hashlib.blake2b(plan.read_bytes(), digest_size=6).hexdigest()
        wait([
            task(
                f"verify-{tag}-{i}",
                "verify",
                {
                    **verifier,
                    "candidates": candidates,
                    "images": images,
                    "pairs": plan,
                    "shard": [i, parts],
                    "out": os.fspath(verified / f"plan_{tag}_{i}_of_{parts}.jsonl"),
                    "feature_cache": cache,
                },
            )
            for i in range(parts)
        ], f"verify round {round_no} ({todo} pairs)")
    raise RuntimeError("the builder did not finish in 10 000 rounds")
