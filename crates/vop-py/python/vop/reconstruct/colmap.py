"""pycolmap's extraction, matching and mapping as one :func:`vop.reconstruct` call configures them:
the user's settings, vop's per-scene start, the relaxed floors, the seed, threads and device."""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator, Optional

from .database import Database
from .relax import RELAXED
from .scenes import Component
from .settings import Settings, device_of, nest


@contextlib.contextmanager
def quiet_glog(pycolmap, quiet: bool) -> Iterator[None]:
    """COLMAP's glog at ERROR while ``quiet`` (its INFO and WARNING lines run to thousands per
    run); the caller's level is restored after."""
    if not quiet:
        yield
        return
    before = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 2
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = before


def _stage(progress: Optional[Callable[..., Any]], total: int, desc: str):
    return progress(total=total, desc=desc) if progress is not None else None


class Colmap:
    """One call's COLMAP: every function of pycolmap vop uses, with the call's options."""

    def __init__(self, pycolmap, settings: Settings, images: Path, db: Path, threads: int, device: str,
                 progress: Optional[Callable[..., Any]] = None):
        self.pc = pycolmap
        self.settings = settings
        self.images = images
        self.db = db
        self.threads = threads
        self.device = device_of(pycolmap, device)
        self.progress = progress

    def extract(self, names: list[str]) -> None:
        """SIFT for ``names`` only (the photos the database lacks)."""
        pc, s = self.pc, self.settings
        fopts = pc.FeatureExtractionOptions()
        fopts.num_threads = self.threads
        fopts.sift.max_num_features = s.max_features
        reader = pc.ImageReaderOptions()
        if s.camera_model is not None:
            reader.camera_model = s.camera_model
        mode = pc.CameraMode.SINGLE if s.single_camera else pc.CameraMode.AUTO
        bar = _stage(self.progress, len(names), "SIFT (COLMAP)")
        pc.extract_features(str(self.db), str(self.images), image_names=list(names), camera_mode=mode,
                            reader_options=reader, extraction_options=fopts, device=self.device)
        if bar is not None:
            bar.update(len(names))
            bar.close()

    def match(self, pairs_file: Path) -> None:
        """COLMAP's matching and two-view RANSAC (seeded) on a pairs file; pairs the database
        already holds are skipped by COLMAP. The relative pose of each verified pair is kept: the
        relaxed models' check reads it."""
        pc = self.pc
        mopts = pc.FeatureMatchingOptions()
        mopts.num_threads = self.threads
        vopts = pc.TwoViewGeometryOptions()
        vopts.ransac.random_seed = self.settings.seed
        vopts.compute_relative_pose = True
        popts = pc.ImportedPairingOptions()
        popts.match_list_path = str(pairs_file)
        pc.match_image_pairs(str(self.db), matching_options=mopts, pairing_options=popts,
                             verification_options=vopts, device=self.device)

    def _incremental(self, comp: Component, ids: dict[str, int], seed: int, use_pair: bool, fix_existing: bool):
        pc = self.pc
        opts = pc.IncrementalPipelineOptions()
        m = opts.mapper
        m.init_min_num_inliers, m.init_min_tri_angle, m.init_max_forward_motion = comp.thresholds
        if comp.relaxed:
            m.abs_pose_min_num_inliers = RELAXED["abs_pose_min_num_inliers"]
            m.abs_pose_min_inlier_ratio = RELAXED["abs_pose_min_inlier_ratio"]
            m.filter_min_tri_angle = RELAXED["filter_min_tri_angle"]
            opts.triangulation.min_angle = RELAXED["triangulation_min_angle"]
            if Database(self.pc, self.db).focal_known(comp.images):
                # Looser floors on a thin graph let bundle adjustment drift the intrinsics (lund:
                # focal lengths of -205 px and 10⁶ px); where EXIF gives the focal length it is
                # kept, with the distortion COLMAP starts from.
                opts.ba_refine_focal_length = False
                opts.ba_refine_extra_params = False
        # The user's options win over vop's start and floors (not over what vop owns: checked).
        if self.settings.mapper_options:
            opts.mergedict(nest(self.settings.mapper_options))
        opts.num_threads = self.threads
        opts.random_seed = seed
        opts.image_names = [n for n in comp.images if n in ids]
        opts.fix_existing_frames = fix_existing
        if use_pair and comp.init_pair is not None and all(n in ids for n in comp.init_pair):
            opts.init_image_id1 = ids[comp.init_pair[0]]
            opts.init_image_id2 = ids[comp.init_pair[1]]
        return opts

    def map(self, comp: Component, ids: dict[str, int], work: Path, seed: int, start: Any = None,
            fix_existing: bool = False) -> list[Any]:
        """The mapper on one scene: its models, largest first. ``start``: a model to continue
        (its poses kept fixed with ``fix_existing``). From scratch the incremental mapper starts
        at vop's initial pair, and without it when that start fails; the global mapper takes
        the scene's verified pairs whole."""
        work.mkdir(parents=True, exist_ok=True)
        bar = _stage(self.progress, len(comp.images), f"mapping scene {comp.scene}")
        callback = (lambda: bar.update(1)) if bar is not None else None
        try:
            if self.settings.mapper == "global":
                return self._global(comp, ids, work, seed)
            tries = [False] if start is not None else ([True, False] if comp.init_pair else [False])
            best: list[Any] = []
            for use_pair in tries:
                out = Path(tempfile.mkdtemp(prefix="map-", dir=work))
                inp = ""
                if start is not None:
                    inp = str(out / "input")
                    Path(inp).mkdir()
                    start.write(inp)
                opts = self._incremental(comp, ids, seed, use_pair, fix_existing)
                recs = self.pc.incremental_mapping(str(self.db), str(self.images), str(out),
                                                   options=opts, input_path=inp, next_image_callback=callback)
                shutil.rmtree(out, ignore_errors=True)
                models = sorted(recs.values(), key=lambda r: -r.num_reg_images())
                if models and (not best or models[0].num_reg_images() > best[0].num_reg_images()):
                    best = models
                    if models[0].num_reg_images() >= len(comp.images):
                        break
            return best
        finally:
            if bar is not None:
                bar.close()

    def _global(self, comp: Component, ids: dict[str, int], work: Path, seed: int) -> list[Any]:
        pc = self.pc
        opts = pc.GlobalPipelineOptions()
        if self.settings.mapper_options:
            opts.mergedict(nest(self.settings.mapper_options))
        opts.num_threads = self.threads
        opts.random_seed = seed
        opts.image_names = [n for n in comp.images if n in ids]
        out = Path(tempfile.mkdtemp(prefix="map-", dir=work))
        recs = pc.global_mapping(str(self.db), str(self.images), str(out), options=opts)
        shutil.rmtree(out, ignore_errors=True)
        return sorted(recs.values(), key=lambda r: -r.num_reg_images())
