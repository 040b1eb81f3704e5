"""hloc's HDF5 files in and out (needs h5py: ``pip install "vop-sfm[hloc]"``).

hloc keeps one group per image name (a name with ``/`` is a nested group):

- global descriptors (``pairs_from_retrieval``'s input): ``<name>/global_descriptor`` (G,);
- local features (``extract_features``): ``<name>/keypoints`` (N × 2, pixel coordinates with the
  centre of the top-left pixel at (0, 0)), ``descriptors`` (D × N), ``scores`` (N), ``image_size``
  (width, height);
- matches (``match_features``): ``<pair>/matches0`` (int16, N0: index into the second image's
  keypoints or -1) and ``matching_scores0`` (float16), ``<pair>`` = ``names_to_pair(name0, name1)``
  (each name with ``/`` replaced by ``-``, joined by ``/``).

:func:`vop.pairs_from_overlap` reads these when given h5 paths; this module holds the readers and
the writer.
"""

from __future__ import annotations

import contextlib
import os
from typing import Any, Iterator, Optional, Union

import numpy as np

from ._native import VopError

PathLike = Union[str, "os.PathLike[str]"]
HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"


def is_h5(path: Any) -> bool:
    """Whether ``path`` names an HDF5 file (by its signature, whatever its extension)."""
    if not isinstance(path, (str, os.PathLike)) or not os.path.isfile(path):
        return False
    with open(path, "rb") as f:
        return f.read(8) == HDF5_MAGIC


def _h5py():
    try:
        import h5py  # noqa: PLC0415
    except ImportError as e:  # pragma: no cover - the message is the test
        raise ImportError('hloc files need h5py: pip install "vop-sfm[hloc]"') from e
    return h5py


# Largest dataset read from an hloc file (a damaged or hostile file can declare a chunked dataset
# of any shape without storing it; reading it would allocate all of it).
MAX_DATASET_BYTES = 1 << 30


@contextlib.contextmanager
def _reading(path: PathLike) -> Iterator[Any]:
    """The open file; every failure to read it (a truncated or damaged file, a group or dataset
    that is not what hloc writes) becomes one :class:`VopError` line naming the file."""
    h5py = _h5py()
    try:
        with h5py.File(os.fspath(path), "r") as f:
            yield f
    except VopError:
        raise
    except (OSError, KeyError, ValueError, TypeError, IndexError, RuntimeError) as e:
        reason = " ".join(str(e).split()) or type(e).__name__
        raise VopError(f"{os.fspath(path)}: not a readable hloc file ({reason})") from e


def _array(path: PathLike, dataset: Any, dtype: Any) -> np.ndarray:
    """A dataset as an array of ``dtype``, refused when it would take over MAX_DATASET_BYTES."""
    size = int(np.prod(dataset.shape, dtype=np.float64)) * np.dtype(dtype).itemsize
    if size > MAX_DATASET_BYTES:
        raise VopError(f"{os.fspath(path)}: dataset {dataset.name} declares {size} bytes "
                       f"(more than {MAX_DATASET_BYTES}): not an hloc file vop reads")
    return np.ascontiguousarray(dataset, dtype=dtype)


def names_with(path: PathLike, dataset: str) -> list[str]:
    """Every image name of an hloc file that has ``dataset``, sorted."""
    h5py = _h5py()
    names = []
    with _reading(path) as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset) and name.rsplit("/", 1)[-1] == dataset:
                names.append(name.rsplit("/", 1)[0] if "/" in name else "")
        f.visititems(visit)
    return sorted(n for n in names if n)


def read_global(path: PathLike) -> tuple[list[str], np.ndarray]:
    """(names, global descriptors N × G float32) of an hloc global-descriptor file."""
    names = names_with(path, "global_descriptor")
    with _reading(path) as f:
        rows = [_array(path, f[n]["global_descriptor"], np.float32).ravel() for n in names]
        if len({len(r) for r in rows}) > 1:
            raise VopError(f"{os.fspath(path)}: global descriptors of different lengths")
        desc = np.stack(rows) if names else np.zeros((0, 0), np.float32)
    return names, desc


def read_local(path: PathLike, names: list[str]) -> list[tuple[np.ndarray, np.ndarray, Optional[np.ndarray], tuple[int, int]]]:
    """Keypoints (N × 2), descriptors (D × N), scores (N or None) and (width, height) of ``names``
    from an hloc local-feature file, as vop's verifier takes them."""
    out = []
    with _reading(path) as f:
        for n in names:
            if n not in f:
                raise VopError(f"{os.fspath(path)}: no local features for {n}")
            g = f[n]
            kp = _array(path, g["keypoints"], np.float32)
            desc = _array(path, g["descriptors"], np.float32)
            scores = _array(path, g["scores"], np.float32) if "scores" in g else None
            w, h = (int(v) for v in _array(path, g["image_size"], np.int64).ravel()[:2])
            out.append((kp, desc, scores, (w, h)))
    return out


def names_to_pair(name0: str, name1: str, separator: str = "/") -> str:
    """hloc's key of a pair in a matches file."""
    return separator.join((name0.replace("/", "-"), name1.replace("/", "-")))


def write_matches(path: PathLike, names: list[str], edges: list[tuple[int, int, np.ndarray]],
                  keypoint_counts: list[int]) -> int:
    """Writes ``edges`` ((a, b, inlier matches M × 2 into the keypoints of a and b)) as an hloc
    matches file, atomically: ``matches0`` of image a (-1 where a keypoint has no match) and
    ``matching_scores0`` (1 for a verified match). Returns the pairs written."""
    h5py = _h5py()
    tmp = os.fspath(path) + ".tmp"
    with h5py.File(tmp, "w") as f:
        for a, b, m in edges:
            matches0 = np.full(keypoint_counts[a], -1, dtype=np.int16)
            scores0 = np.zeros(keypoint_counts[a], dtype=np.float16)
            if len(m):
                if keypoint_counts[b] > np.iinfo(np.int16).max:
                    raise ValueError(f"{names[b]}: more keypoints than hloc's int16 matches can index")
                matches0[m[:, 0]] = m[:, 1].astype(np.int16)
                scores0[m[:, 0]] = 1.0
            g = f.create_group(names_to_pair(names[a], names[b]))
            g.create_dataset("matches0", data=matches0)
            g.create_dataset("matching_scores0", data=scores0)
    os.replace(tmp, path)
    return len(edges)


def rank_global(names: list[str], desc: np.ndarray, num_matched: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """hloc's retrieval ranking: each image's ``num_matched`` best others by the dot product of
    the global descriptors (ties by name order). Returns (query, db, score, rank) arrays."""
    sim = desc @ desc.T
    np.fill_diagonal(sim, -np.inf)
    k = min(num_matched, len(names) - 1)
    q, d, s, r = [], [], [], []
    for i in range(len(names)):
        order = np.argsort(-sim[i], kind="stable")[:k]
        q += [i] * len(order)
        d += order.tolist()
        s += sim[i, order].tolist()
        r += list(range(1, len(order) + 1))
    return (np.array(q, dtype=np.int64), np.array(d, dtype=np.int64), np.array(s, dtype=np.float32),
            np.array(r, dtype=np.int64))
