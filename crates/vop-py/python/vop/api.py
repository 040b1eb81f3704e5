"""The pipeline's calls (the package's API, re-exported by ``vop``): each builds the request the
``vop`` command line builds and runs it in-process through ``vop._native``."""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Optional, Sequence, Union

import numpy as np

from . import _native
from ._native import VopError


PathLike = Union[str, "os.PathLike[str]"]


def _fields(request: Mapping[str, Any]) -> dict:
    """The request's set fields (None means unset); paths, tuples and numpy scalars cross into
    Rust as they are."""
    return {k: v for k, v in request.items() if v is not None}


def _call(command: str, request: Mapping[str, Any], *, seed: int = 0, threads: int = 0, quiet: bool = True,
          logger: Optional[logging.Logger] = None, progress: Optional[Callable[..., Any]] = None) -> Any:
    """Runs one pipeline request (``vop <command>``'s fields as keywords; None means unset).
    Returns the command's outcome: for a graph, the number of pairs still to verify when a graph
    with ``verified`` stops early, else ``{"report": …, "scenes": {name: label}}``; for retrieve,
    the candidates' arrays; otherwise None.

    Every public function takes the same four keywords: ``threads`` (0 = all cores; results do not
    depend on it), ``quiet`` (False also prints notes and skipped files on stderr), ``logger`` (a
    :class:`logging.Logger` for this call's messages and log events; default ``logging.getLogger("vop")``,
    whose level decides how much is logged) and ``progress`` (a tqdm-compatible factory, e.g.
    ``tqdm.tqdm``: called as ``progress(total=N, desc=STAGE)`` per stage, then ``update(n)`` and
    ``close()``). Ctrl-C stops a call at its next check (between images or pairs) and raises
    ``KeyboardInterrupt``; nothing is written then."""
    fields = _fields(request)
    return _native.run(command, fields, int(seed), int(threads), bool(quiet), logger, progress)


def read_pairs(path: PathLike) -> list[tuple[str, str]]:
    """The pairs of a pairs file (hloc or COLMAP convention), in file order."""
    text = Path(path).read_text()
    return [tuple(line.split()[:2]) for line in text.splitlines() if line.strip() and not line.startswith("#")]  # type: ignore[misc]


@dataclass
class PairsResult:
    """What :func:`pairs` and :func:`build_graph` chose: the pairs written to ``output``, the
    components of the verified graph (largest first; singletons last), and the JSON report
    (every statistic and setting, docs/formats.md)."""

    output: Path
    pairs: list[tuple[str, str]]
    components: list[list[str]]
    report: dict = field(repr=False)
    #: Each photo's scene label (``"scene_K"``, K from the largest component) or None for an
    #: outlier (a component below ``scene_min_size``, default 3): what ``--scenes`` writes.
    scenes: dict = field(default_factory=dict, repr=False)

    @property
    def stats(self) -> dict:
        """The builder's counters (skipped, successful, failed RANSACs, …)."""
        return self.report["stats"]


def _result(output: Path, built: Mapping[str, Any]) -> PairsResult:
    """A finished graph's result: its pairs file, and the report and scene labels the call
    returned (the report is the file ``report=`` writes, as a dict)."""
    data = built["report"]
    comps = [s["images"] for s in data.get("scenes", [])] + [[s] for s in data.get("singletons", [])]
    return PairsResult(output=output, pairs=read_pairs(output), components=comps, report=data,
                       scenes=dict(sorted(built["scenes"].items())))


def _with_report(command: str, request: dict, report: Optional[PathLike], output: Path, **run: Any) -> Optional[PairsResult]:
    """Runs a graph-building request (its report also written to ``report`` where given); None
    when it stops at pairs still to verify."""
    built = _call(command, {**request, "report": report}, **run)
    if isinstance(built, int):
        return None
    return _result(output, built)


def pairs(
    image_dir: PathLike,
    output: PathLike = "pairs.txt",
    *,
    top_k: int = 10,
    embedder: str = "bow",
    seed: int = 0,
    report: Optional[PathLike] = None,
    threads: int = 0,
    quiet: bool = True,
    logger: Optional[logging.Logger] = None,
    progress: Optional[Callable[..., Any]] = None,
    **options: Any,
) -> PairsResult:
    """Images → verified pairs file: index, retrieve and build the graph in one go (``vop pairs``).

    ``output`` gets the pairs (COLMAP ``matches_importer`` convention unless ``format="hloc"``).
    Any other ``vop pairs`` flag is a keyword: ``database="db.db"`` (a COLMAP database of vop's
    verified matches), ``colmap_db="colmap.db"`` (verify with COLMAP's own SIFT and write the
    two-view geometries into it), ``min_inliers=30``, ``prefilter=20``, ``gps="off"``, …
    """
    out = Path(output)
    request = {"image_dir": image_dir, "out": out, "embedder": embedder, "top_k": top_k, **options}
    result = _with_report("pairs", request, report, out, seed=seed, threads=threads, quiet=quiet, logger=logger, progress=progress)
    assert result is not None
    return result


def vocab(image_dir: PathLike, output: PathLike, *, seed: int = 0, threads: int = 0, quiet: bool = True,
          logger: Optional[logging.Logger] = None, progress: Optional[Callable[..., Any]] = None, **options: Any) -> Path:
    """Learns the bag-of-words vocabulary of a collection once, for sharded indexing (``vop vocab``)."""
    _call("vocab", {"image_dir": image_dir, "out": output, **options}, seed=seed, threads=threads, quiet=quiet,
          logger=logger, progress=progress)
    return Path(output)


def index(
    image_dir: PathLike,
    output: PathLike,
    *,
    embedder: str = "bow",
    shard: Optional[tuple[int, int]] = None,
    vocab: Optional[PathLike] = None,
    seed: int = 0,
    threads: int = 0,
    quiet: bool = True,
    logger: Optional[logging.Logger] = None,
    progress: Optional[Callable[..., Any]] = None,
    **options: Any,
) -> Path:
    """Images → index file of patch + global embeddings (``vop index``). ``shard=(i, n)`` embeds
    the i-th of n slices (with a shared ``vocab`` for the bag-of-words embedder); :func:`merge`
    joins them into exactly the single run's index."""
    request = {"image_dir": image_dir, "out": output, "embedder": embedder, "shard": shard, "vocab": vocab, **options}
    _call("index", request, seed=seed, threads=threads, quiet=quiet, logger=logger, progress=progress)
    return Path(output)


def merge(shards: Sequence[PathLike], output: PathLike, *, threads: int = 0, quiet: bool = True,
          logger: Optional[logging.Logger] = None) -> Path:
    """Joins index shards, or candidates files of query slices, into one (``vop merge``)."""
    _call("merge", {"shards": list(shards), "out": output}, threads=threads, quiet=quiet, logger=logger)
    return Path(output)


@dataclass
class Candidates:
    """Ranked candidate pairs as arrays: ``names[query[i]]`` ranks ``names[db[i]]`` at
    ``rank[i]`` (1 = best) with overlap score ``score[i]``."""

    names: list[str]
    query: np.ndarray
    db: np.ndarray
    score: np.ndarray
    rank: np.ndarray
    settings: dict = field(repr=False)

    def __len__(self) -> int:
        return len(self.query)

    def top(self, k: int) -> "Candidates":
        """Only the candidates of rank ≤ k."""
        keep = self.rank <= k
        return Candidates(self.names, self.query[keep], self.db[keep], self.score[keep], self.rank[keep], self.settings)

    def name_pairs(self) -> list[tuple[str, str]]:
        """(query name, candidate name) per row."""
        return [(self.names[q], self.names[d]) for q, d in zip(self.query.tolist(), self.db.tolist())]

    def save(self, path: PathLike) -> Path:
        """Writes the candidates with their scores and ranks as a candidates file (atomically), which
        ``vop graph``, :func:`build_graph` and :func:`load_candidates` read back."""
        _native.write_candidates(os.fspath(path), list(self.names), self.query.tolist(), self.db.tolist(),
                                 [float(s) for s in self.score.tolist()], self.rank.tolist(),
                                 self.settings or None)
        return Path(path)


def _candidates(t: tuple) -> Candidates:
    names, q, d, s, r, settings = t
    return Candidates(names, q, d, s, r, settings or {})


def load_candidates(path: PathLike) -> Candidates:
    """Reads a candidates file (``vop retrieve`` output) into arrays."""
    return _candidates(_native.read_candidates(os.fspath(path)))


def retrieve(
    index_file: PathLike,
    output: Optional[PathLike] = None,
    *,
    top_k: int = 10,
    queries: Optional[tuple[int, int]] = None,
    seed: int = 0,
    threads: int = 0,
    quiet: bool = True,
    logger: Optional[logging.Logger] = None,
    progress: Optional[Callable[..., Any]] = None,
    **options: Any,
) -> Candidates:
    """Index → ranked candidates (``vop retrieve``): global prefilter, then patch radius voting.
    Writes ``output`` (nothing when None) and returns the candidates as arrays.
    ``queries=(i, n)`` ranks only the i-th query slice (merge the files with :func:`merge`)."""
    request = {"index": index_file, "out": output, "top_k": top_k, "queries": queries, **options}
    return _candidates(_call("retrieve", request, seed=seed, threads=threads, quiet=quiet, logger=logger,
                             progress=progress))


def build_graph(
    candidates: PathLike,
    image_dir: PathLike,
    output: PathLike = "pairs.txt",
    *,
    verified: Optional[Sequence[PathLike]] = None,
    plan: Optional[PathLike] = None,
    seed: int = 0,
    report: Optional[PathLike] = None,
    threads: int = 0,
    quiet: bool = True,
    logger: Optional[logging.Logger] = None,
    progress: Optional[Callable[..., Any]] = None,
    **options: Any,
) -> Optional[PairsResult]:
    """Candidates → verified pose graph → pairs file (``vop graph``).

    With ``verified`` (files or folders of :func:`verify` outputs made anywhere) the builder
    verifies nothing itself: it returns None and writes the pairs still needed to ``plan`` until
    every round it needs is answered, then writes exactly the in-process run's outputs."""
    out = Path(output)
    request = {"candidates": candidates, "images": image_dir, "out": out, **options}
    if verified is not None:
        if plan is None:
            raise ValueError("verified= needs plan= (where the pairs still to verify go)")
        request.update(verified=list(verified), plan=plan)
    return _with_report("graph", request, report, out, seed=seed, threads=threads, quiet=quiet, logger=logger, progress=progress)


class Planner:
    """:func:`build_graph` with ``verified`` that stays between rounds, for a scheduler's driver.

    The builder runs once, in a thread of its own, and waits at each window of pairs nobody has
    verified; :meth:`step` reads only the verified files it has not read before (every file of
    the ``verified`` folders on the first step, so a restarted driver resumes) and lets it go on.
    The rounds, their plans and the outputs are exactly those of calling :func:`build_graph` once
    per round, which re-reads every record and replays the builder each time::

        planner = vop.Planner("candidates.txt", "images/", "pairs.txt", verified=["verified/"])
        while isinstance(todo := planner.step("plan.txt"), int):
            ...  # verify plan.txt into verified/ (vop.verify, anywhere)
        result = todo  # a PairsResult
    """

    def __init__(
        self,
        candidates: PathLike,
        image_dir: PathLike,
        output: PathLike = "pairs.txt",
        *,
        verified: Sequence[PathLike],
        seed: int = 0,
        report: Optional[PathLike] = None,
        **options: Any,
    ) -> None:
        self.output = Path(output)
        request = {"candidates": candidates, "images": image_dir, "out": self.output, "verified": list(verified),
                   "report": report, **options}
        fields = _fields(request)
        self._native = _native.Planner(fields, int(seed))

    def step(self, plan: PathLike) -> Union[int, PairsResult]:
        """The number of pairs the next round needs, written to ``plan`` (``vop graph --plan``'s
        format), or, once nothing is missing, the :class:`PairsResult` of the written outputs."""
        step = self._native.step(os.fspath(plan))
        if isinstance(step, int):
            return step
        return _result(self.output, step)

    @property
    def records(self) -> int:
        """Verified pairs read so far."""
        return self._native.records()


def verify(
    candidates: PathLike,
    image_dir: PathLike,
    pairs_file: PathLike,
    output: PathLike,
    *,
    shard: Optional[tuple[int, int]] = None,
    seed: int = 0,
    threads: int = 0,
    quiet: bool = True,
    logger: Optional[logging.Logger] = None,
    progress: Optional[Callable[..., Any]] = None,
    **options: Any,
) -> Path:
    """Verifies the pairs of ``pairs_file`` (a :func:`build_graph` plan) into a verified-pairs
    file (``vop verify``); ``feature_cache="dir/"`` shares features between machines."""
    request = {"candidates": candidates, "images": image_dir, "pairs": pairs_file, "out": output, "shard": shard, **options}
    _call("verify", request, seed=seed, threads=threads, quiet=quiet, logger=logger, progress=progress)
    return Path(output)


def positions(
    candidates: PathLike,
    image_dir: PathLike,
    output: PathLike,
    *,
    pose_prior: Optional[PathLike] = None,
    threads: int = 0,
    quiet: bool = True,
    logger: Optional[logging.Logger] = None,
    progress: Optional[Callable[..., Any]] = None,
) -> Path:
    """Reads the candidates' photo positions (EXIF GPS, or ``pose_prior``'s CSV) once into a file
    (``vop positions``) for :func:`build_graph` ``positions=``: planning rounds then read no photo."""
    request = {"candidates": candidates, "images": image_dir, "out": output, "pose_prior": pose_prior}
    _call("positions", request, threads=threads, quiet=quiet, logger=logger, progress=progress)
    return Path(output)


@dataclass
class Embeddings:
    """A collection's embeddings: ``patches[i]`` (256 × D, the 16 × 16 grid row-major) and
    ``global_[i]`` (G) belong to ``names[i]``."""

    names: list[str]
    patches: np.ndarray
    global_: np.ndarray
    embedder: dict = field(default_factory=dict, repr=False)


def load_index(path: PathLike) -> Embeddings:
    """Reads an index file into numpy arrays (float32)."""
    names, patches, glob, embedder = _native.read_index(os.fspath(path))
    return Embeddings(names, patches, glob, embedder or {})


def _retrieval_options(top_k: int, options: Mapping[str, Any]) -> dict:
    return {"top_k": int(top_k), **_fields(options)}


def pairs_from_overlap(
    descriptors: Union[PathLike, Embeddings, Mapping[str, Any]],
    output: PathLike,
    num_matched: int = 10,
    *,
    format: str = "hloc",
    seed: int = 0,
    threads: int = 0,
    features: Optional[PathLike] = None,
    matches: Optional[PathLike] = None,
    image_dir: Optional[PathLike] = None,
    **options: Any,
) -> Candidates:
    """hloc's ``pairs_from_retrieval`` with VOP's overlap score: ranks every image against the
    others and writes each image's ``num_matched`` best as a pairs file (hloc convention: one line
    per direction; ``format="colmap"`` for one per unordered pair).

    ``descriptors`` is an index file (``vop index``: ranked exactly as ``vop retrieve`` ranks
    it), an :class:`Embeddings`, or a mapping with ``names`` (N), ``patches`` (N × 256 × D) and
    ``global`` (N × G) arrays — e.g. your own model's patch tokens (the result's ``query``/``db``
    index your ``names`` in your order), ranked with the defaults of a learned model (TF-IDF on, ε
    at the median, as for ``vop index --embeddings``). Retrieval settings are keywords with ``vop
    retrieve``'s names and defaults (``prefilter``, ``mode``, ``tfidf``, ``no_tfidf``, ``epsilon``,
    ``radius``, ``epsilon_quantile``, …).

    ``descriptors`` may also be hloc's global-descriptor file (``<name>/global_descriptor``, see
    :mod:`vop.hloc`): its images are ranked by the global descriptor, as hloc ranks them (a global
    descriptor has no patch grid to vote with). With ``features`` (hloc's local-feature file, 128-d
    descriptors) vop's builder then verifies those candidates with them — RANSAC only where an edge
    joins two components — and ``output`` gets the pairs it keeps; ``matches`` (optional) gets their
    verified matches as hloc's matches file, so ``hloc.reconstruction.main(sfm_dir, images, output,
    features, matches)`` runs next. Builder settings are keywords with ``vop graph``'s names."""
    from . import hloc as _hloc  # noqa: PLC0415

    if _hloc.is_h5(descriptors):
        names, glob = _hloc.read_global(descriptors)
        if len(names) < 2:
            raise VopError(f"{os.fspath(descriptors)}: fewer than two images with a global_descriptor")
        q, d, s, r = _hloc.rank_global(names, glob, num_matched)
        c = Candidates(names, q, d, s, r, {})
        if features is None:
            if matches is not None:
                raise ValueError("matches= needs features= (the local features to verify with)")
            _native.write_pairs(os.fspath(output), names, list(zip(q.tolist(), d.tolist())), format)
            return c
        local = _hloc.read_local(features, names)
        # Without the photos there are no positions to read: GPS off, and `images` names nothing.
        request = {"images": image_dir if image_dir is not None else ".", "out": output, "format": format,
                   **({"gps": "off"} if image_dir is None else {}), **options}
        fields = _fields(request)
        columns = (q.tolist(), d.tolist(), [float(x) for x in s.tolist()], r.tolist())
        edges = _native.graph_from_features(fields, list(names), columns, local, int(seed), int(threads))
        if matches is not None:
            _hloc.write_matches(matches, names, edges, [len(f[0]) for f in local])
        return c
    if features is not None or matches is not None:
        raise ValueError("features= and matches= go with hloc's global-descriptor file")
    if isinstance(descriptors, (str, os.PathLike)):
        # An index keeps its embedder's own retrieval defaults: rank it as `vop retrieve` does.
        c = retrieve(descriptors, top_k=num_matched, seed=seed, threads=threads, **options)
        _native.write_pairs(os.fspath(output), c.names, list(zip(c.query.tolist(), c.db.tolist())), format)
        return c
    if isinstance(descriptors, Embeddings):
        names, patches, glob = descriptors.names, descriptors.patches, descriptors.global_
    else:
        names = [str(n) for n in descriptors["names"]]
        patches, glob = descriptors["patches"], descriptors["global"]
    patches = np.ascontiguousarray(patches, dtype=np.float32)
    glob = np.ascontiguousarray(glob, dtype=np.float32)
    c = _candidates(_native.retrieve_arrays(list(names), patches, glob, _retrieval_options(num_matched, options), int(seed), int(threads)))
    c = _in_order(c, list(names))
    _native.write_pairs(os.fspath(output), c.names, list(zip(c.query.tolist(), c.db.tolist())), format)
    return c


def _in_order(c: Candidates, names: list[str]) -> Candidates:
    """``c`` with positions into the caller's ``names`` (vop ranks in name order), rows grouped by
    query in the caller's order, ranks ascending."""
    at = {n: i for i, n in enumerate(names)}
    perm = np.array([at[n] for n in c.names], dtype=np.int64)
    q, d = perm[c.query], perm[c.db]
    order = np.lexsort((c.rank, q))
    return Candidates(names, q[order], d[order], c.score[order], c.rank[order], c.settings)

