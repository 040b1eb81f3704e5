"""Type stubs of the Rust extension (crates/vop-py/src/lib.rs). Use the wrappers in ``vop``."""

from typing import Any, Optional

import numpy as np
import numpy.typing as npt

__version__: str
#: The looser registration a stalled or forward-moving scene is mapped with
#: (``vop_export::mapper::FORWARD_REGISTRATION``): abs_pose_min_num_inliers,
#: abs_pose_min_inlier_ratio, filter_min_tri_angle, triangulation_min_angle.
FORWARD_REGISTRATION: dict[str, float]
#: Inliers at which a verified pair ties two photos (the builder's recommended ``min_inliers``).
MIN_TIE_INLIERS: int

class VopError(Exception):
    """A vop command failed: ``args[0]`` is the CLI's one-line message, ``code`` its exit code
    (1 usage or input error, 2 vop could not finish)."""

    code: int

def run(command: str, request: str, seed: int = 0, threads: int = 0, quiet: bool = True,
        logger: Optional[Any] = None, progress: Optional[Any] = None) -> Optional[int]:
    """Runs the pipeline request of ``vop <command>`` given as a JSON object of its field names (the
    flags' names with underscores) on a worker thread, GIL released; Ctrl-C stops it and raises
    KeyboardInterrupt. Messages go to ``logger`` (a logging.Logger, default "vop"), stages to
    ``progress`` (a tqdm-like factory). Returns the pairs still to verify when a graph with
    ``verified`` stops at a round that needs more, else None."""

class Planner:
    """A ``graph`` request with ``verified`` that stays between rounds: the builder runs once, and
    each step reads only the verified files not read before."""

    def __init__(self, request: str, seed: int = 0) -> None: ...
    def step(self, plan: str) -> Optional[int]:
        """Pairs written to ``plan`` for the next round, or None once every output is written."""
    def records(self) -> int:
        """Verified pairs read so far."""

def read_candidates(
    path: str,
) -> tuple[list[str], npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float32], npt.NDArray[np.int64], str]:
    """(names, query, db, score, rank, settings JSON) of a candidates file."""

def read_index(path: str) -> tuple[list[str], npt.NDArray[np.float32], npt.NDArray[np.float32], str]:
    """(names, patches [N, 256, D], global [N, G], embedder JSON) of an index file."""

def retrieve_arrays(
    names: list[str],
    patches: npt.NDArray[np.float32],
    global_: npt.NDArray[np.float32],
    options: str,
    seed: int,
    threads: int,
) -> tuple[list[str], npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float32], npt.NDArray[np.int64], str]:
    """Candidates from embeddings as arrays; ``options`` is a JSON object of ``vop retrieve``'s settings."""

def write_pairs(path: str, names: list[str], pairs: list[tuple[int, int]], format: str) -> int:
    """Writes a pairs file atomically ("hloc" or "colmap" convention); returns the lines written."""

def write_candidates(path: str, names: list[str], query: list[int], db: list[int], score: list[float],
                     rank: list[int], settings: str) -> int:
    """Writes a candidates file atomically (settings: the JSON it was ranked with, or empty)."""
