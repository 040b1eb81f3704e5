"""vop — which image pairs should Structure-from-Motion match?

The pipeline in a few calls, in the style of hloc and pycolmap::

    import vop
    result = vop.pairs("images/", "pairs.txt")          # images → verified pairs file
    result.pairs, result.components, result.report       # what was chosen, and why

Every function builds the same request the ``vop`` command line builds and runs it in-process, with
the GIL released: any ``vop`` flag is a keyword argument (``min_inliers=30`` is ``--min-inliers 30``,
``no_tfidf=True`` is ``--no-tfidf``), with the same defaults and byte-identical outputs for the same
seed; a keyword no flag has is refused. Errors raise :class:`VopError` with the one-line message the
CLI prints. Arrays are numpy: :func:`load_index` gives a collection's patch and
global embeddings, :func:`retrieve` returns candidate scores as arrays, and
:func:`pairs_from_overlap` ranks embeddings of your own model. :mod:`vop.ray` runs the stages as Ray
tasks over a cluster. :func:`reconstruct` goes on to COLMAP models (pycolmap), mapping every
component and closing the loop with the mapper where it leaves photos out.
"""

from . import _native
from ._native import VopError
from .api import (
    Candidates,
    Embeddings,
    PairsResult,
    Planner,
    build_graph,
    index,
    load_candidates,
    load_index,
    merge,
    pairs,
    pairs_from_overlap,
    positions,
    read_pairs,
    retrieve,
    verify,
    vocab,
)
from .reconstruct import ReconstructResult, reconstruct

__all__ = [
    "VopError",
    "PairsResult",
    "Candidates",
    "Embeddings",
    "pairs",
    "index",
    "vocab",
    "merge",
    "retrieve",
    "build_graph",
    "Planner",
    "verify",
    "positions",
    "load_index",
    "load_candidates",
    "pairs_from_overlap",
    "read_pairs",
    "reconstruct",
    "ReconstructResult",
]
__version__ = _native.__version__
