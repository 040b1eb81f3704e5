"""Type stubs of the Rust extension (crates/vop-py/src/lib.rs). Use the wrappers in ``vop``."""

from typing import Any, Optional, Union

import numpy as np
import numpy.typing as npt

__version__: str
#: The looser registration a stalled or forward-moving scene is mapped with
#: (``vop_export::mapper::FORWARD_REGISTRATION``): abs_pose_min_num_inliers,
#: abs_pose_min_inlier_ratio, filter_min_tri_angle, triangulation_min_angle.
FORWARD_REGISTRATION: dict[str, float]
#: Inliers at which a verified pair ties two photos (the builder's recommended ``min_inliers``).
MIN_TIE_INLIERS: int
#: Every setting's default by stage ("embed", "retrieve", "graph"), keyword name → value, from the
#: Rust ``Default`` impls the CLI's flags are checked against.
DEFAULTS: dict[str, dict[str, Any]]

class VopError(Exception):
    """A vop command failed: ``args[0]`` is the CLI's one-line message, ``code`` its exit code
    (1 usage or input error, 2 vop could not finish)."""

    code: int

Candidates = tuple[list[str], npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float32],
                   npt.NDArray[np.int64], Optional[dict[str, Any]]]

def run(command: str, request: dict[str, Any], seed: int = 0, threads: int = 0, quiet: bool = True,
        logger: Optional[Any] = None, progress: Optional[Any] = None) -> Union[None, int, dict[str, Any], Candidates]:
    """Runs the pipeline request of ``vop <command>`` given as a dict of its field names (the
    flags' names with underscores) on a worker thread, GIL released; Ctrl-C stops it and raises
    KeyboardInterrupt. Messages go to ``logger`` (a logging.Logger, default "vop"), stages to
    ``progress`` (a tqdm-like factory). Returns, for ``graph`` and ``pairs``, the pairs still to
    verify when a graph with ``verified`` stops at a round that needs more, else ``{"report": the
    report as a dict, "scenes": {name: "scene_K" or None}}``; for ``retrieve``, the candidates'
    arrays; else None."""

class Planner:
    """A ``graph`` request with ``verified`` that stays between rounds: the builder runs once, and
    each step reads only the verified files not read before."""

    def __init__(self, request: dict[str, Any], seed: int = 0) -> None: ...
    def step(self, plan: str) -> Union[int, dict[str, Any]]:
        """Pairs written to ``plan`` for the next round, or, once every output is written, ``run``'s
        dict of the finished graph."""
    def records(self) -> int:
        """Verified pairs read so far."""

def read_candidates(path: str) -> Candidates:
    """(names, query, db, score, rank, settings dict or None) of a candidates file."""

def read_index(path: str) -> tuple[list[str], npt.NDArray[np.float32], npt.NDArray[np.float32], dict[str, Any]]:
    """(names, patches [N, 256, D], global [N, G], the embedder's record) of an index file."""

def retrieve_arrays(
    names: list[str],
    patches: npt.NDArray[np.float32],
    global_: npt.NDArray[np.float32],
    options: dict[str, Any],
    seed: int,
    threads: int,
) -> Candidates:
    """Candidates from embeddings as arrays; ``options`` is a dict of ``vop retrieve``'s settings."""

def write_pairs(path: str, names: list[str], pairs: list[tuple[int, int]], format: str) -> int:
    """Writes a pairs file atomically ("hloc" or "colmap" convention); returns the lines written."""

def write_candidates(path: str, names: list[str], query: list[int], db: list[int], score: list[float],
                     rank: list[int], settings: Optional[dict[str, Any]]) -> int:
    """Writes a candidates file atomically (settings: what it was ranked with, or None)."""

def graph_from_features(request: dict[str, Any], names: list[str],
                        columns: tuple[list[int], list[int], list[float], list[int]],
                        features: list[tuple[Any, Any, Optional[Any], tuple[int, int]]],
                        seed: int = 0, threads: int = 0) -> list[tuple[int, int, npt.NDArray[np.uint32]]]:
    """``vop graph`` on candidates given as arrays (query, db, score, rank into ``names``) with
    features another tool extracted (hloc's: keypoints N × 2, descriptors D × N, scores, image
    size, one per name); ``request`` holds ``images``, ``out`` and graph settings. Returns every
    output edge with its inlier matches."""
