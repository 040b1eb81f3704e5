"""Images → one COLMAP model per scene, with vop choosing what to match and closing the loop with
the mapper (:func:`reconstruct`; ``python -m vop reconstruct``).

vop's pairs give each scene a spanning forest plus a few loops (~2 pairs per photo). Where a scene
is weak (small baselines, few inliers, a forward-moving camera) COLMAP's mapper can leave photos
out, or a whole scene. :func:`reconstruct` maps every scene of vop's graph on its own, started from
vop's initial pair, then asks the mapper what it left out and matches, for exactly those photos,
the next pairs that tie them to what is registered (:mod:`.rounds`), continuing the model each
round. A scene that cannot start, or stalls with new pairs, gets the mapper's floors relaxed once,
and keeps the relaxed model only if it passes a check against vop's own evidence (:mod:`.relax`).

The modules, in the order a call uses them: :mod:`.settings` (the call's keywords checked and
fingerprinted), :mod:`.state` (what the output folder holds, and what this call must do),
:mod:`.database` (the COLMAP database, through pycolmap's API), :mod:`.scenes`, :mod:`.colmap`
(pycolmap's extraction, matching and mappers, configured), :mod:`.rounds`, :mod:`.relax`,
:mod:`.output` (atomic models, ``scenes.csv``) and :mod:`.run` (one call, start to finish).

Needs ``pycolmap`` (``pip install 'vop-sfm[colmap]'``). COLMAP's two-view RANSAC and mapper are
seeded from ``seed``; with more than one thread its mapper is not reproducible run to run (its own
limitation), ``threads=1`` is.
"""

from .run import ReconstructResult, reconstruct

__all__ = ["ReconstructResult", "reconstruct"]
