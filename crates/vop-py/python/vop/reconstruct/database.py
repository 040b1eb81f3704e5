"""The COLMAP database of a reconstruction, through pycolmap's ``Database`` API: copied from the
user's without touching it, and read for what was matched and what verified."""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import numpy as np

from .. import _native
from .settings import PathLike, error

# Inliers for a verified pair to count as a tie: the builder's recommended `--min-inliers`, from Rust.
MIN_TIE_INLIERS: int = _native.MIN_TIE_INLIERS


def copy_database(src: PathLike, dst: PathLike) -> None:
    """Copies the COLMAP database ``src`` to ``dst`` through SQLite's backup API: what a WAL file
    beside ``src`` still holds is copied too (a file copy would miss it), and ``src`` is opened
    read-only, so the user's database is never modified. ``dst`` is written to a temporary file
    first and renamed into place."""
    dst = Path(dst)
    tmp = dst.with_name(dst.name + ".tmp")
    if tmp.exists():
        tmp.unlink()
    try:
        with sqlite3.connect(f"file:{Path(src).resolve()}?mode=ro", uri=True) as source, \
                sqlite3.connect(tmp) as target:
            source.backup(target)
        source.close()
        target.close()
    except sqlite3.Error as e:
        tmp.unlink(missing_ok=True)
        raise error(f"{os.fspath(src)}: cannot read it as a database ({e})") from e
    os.replace(tmp, dst)


def _bad(pycolmap) -> set:
    c = pycolmap.TwoViewGeometryConfiguration
    return {c.UNDEFINED, c.DEGENERATE, c.WATERMARK}


class Database:
    """Read-only views of ``path`` (opened per read: pycolmap's matcher and mapper write it
    between reads)."""

    def __init__(self, pycolmap, path: Path):
        self.pycolmap = pycolmap
        self.path = path

    def _open(self):
        return self.pycolmap.Database.open(str(self.path))

    def image_ids(self) -> dict[str, int]:
        if not self.path.exists():
            return {}
        with self._open() as db:
            return {img.name: img.image_id for img in db.read_all_images()}

    def with_features(self) -> set[str]:
        """Photos whose keypoints the database holds."""
        if not self.path.exists():
            return set()
        with self._open() as db:
            return {img.name for img in db.read_all_images() if db.exists_keypoints(img.image_id)}

    def focal_known(self, names) -> bool:
        """Whether every photo of ``names`` the database holds has a camera whose focal length
        came from its EXIF (COLMAP's ``has_prior_focal_length``), not from COLMAP's guess."""
        wanted = set(names)
        with self._open() as db:
            cams = {c.camera_id: c for c in db.read_all_cameras()}
            imgs = [img for img in db.read_all_images() if img.name in wanted]
        return bool(imgs) and all(cams[img.camera_id].has_prior_focal_length for img in imgs)

    def _geometries(self):
        names = {}
        with self._open() as db:
            names = {img.image_id: img.name for img in db.read_all_images()}
            pair_ids, geoms = db.read_two_view_geometries()
        for pid, g in zip(pair_ids, geoms):
            a, b = self.pycolmap.pair_id_to_image_pair(pid)
            if a in names and b in names:
                yield names[a], names[b], g

    def geometries(self) -> dict[tuple[str, str], int]:
        """``{(a, b) sorted: inliers}`` of every pair matched (0 where it has no usable geometry)."""
        bad = _bad(self.pycolmap)
        out = {}
        for a, b, g in self._geometries():
            out[tuple(sorted((a, b)))] = 0 if g.config in bad else len(g.inlier_matches)
        return out

    def relative_rotations(self, model) -> dict[tuple[str, str], np.ndarray]:
        """``{(a, b): R}``, b's camera from a's, of every verified pair of photos ``model``
        registers, decomposed with the model's own (refined) cameras. COLMAP's stored pose of an
        uncalibrated pair uses the prior focal length: measured on Strecha fountain (no EXIF) it
        is 4.3° off the ground truth (median), against 0.13° with the model's cameras."""
        pc = self.pycolmap
        cams = {img.name: model.cameras[img.camera_id] for img in model.images.values() if img.has_pose}
        bad = _bad(pc)
        out: dict[tuple[str, str], np.ndarray] = {}
        with self._open() as db:
            names = {img.image_id: img.name for img in db.read_all_images() if img.name in cams}
            points = {i: np.asarray(db.read_keypoints(i))[:, :2].astype(np.float64) for i in names}
            pair_ids, geoms = db.read_two_view_geometries()
        for pid, g in zip(pair_ids, geoms):
            i, j = pc.pair_id_to_image_pair(pid)
            if i not in names or j not in names or g.config in bad or len(g.inlier_matches) < MIN_TIE_INLIERS:
                continue
            a, b = names[i], names[j]
            if pc.estimate_two_view_geometry_pose(cams[a], points[i], cams[b], points[j], g):
                out[(a, b)] = np.asarray(g.cam2_from_cam1.rotation.matrix())
        return out


def verified_graph(geo: dict[tuple[str, str], int]) -> dict[str, dict[str, int]]:
    """``{photo: {partner: inliers}}`` over the pairs with ≥ :data:`MIN_TIE_INLIERS` inliers."""
    out: dict[str, dict[str, int]] = {}
    for (a, b), n in geo.items():
        if n >= MIN_TIE_INLIERS:
            out.setdefault(a, {})[b] = n
            out.setdefault(b, {})[a] = n
    return out
