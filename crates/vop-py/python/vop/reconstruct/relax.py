"""Relaxed mapping, and the check a relaxed model must pass to be kept.

What stalls a forward-moving or small-baseline scene is not a missing pair but COLMAP's
registration and triangulation floors (30 inliers, ratio 0.25, 1.5°): measured on opensfm_lund,
the defaults stall at the same photo whatever pairs are added, and :data:`RELAXED` registers the
street. Looser floors can also admit a wrong pose, so a relaxed model is checked against vop's own
evidence before it replaces a default one (:func:`check`)."""

from __future__ import annotations

import math
from typing import Any, Callable, Optional

import numpy as np

from .scenes import Component

# The mapper's registration and triangulation thresholds once relaxed (COLMAP's defaults: 30
# inliers, ratio 0.25, 1.5°, 1.5°); the same numbers `vop pairs` prints for a forward scene
# (vop_export::mapper::FORWARD_REGISTRATION).
RELAXED = {"abs_pose_min_num_inliers": 15, "abs_pose_min_inlier_ratio": 0.1,
           "filter_min_tri_angle": 0.5, "triangulation_min_angle": 0.5}
# A relaxed model's photo fails when the median angle between its relative rotations in the model
# and those of its verified two-view geometries (decomposed with the model's cameras) exceeds this
# (degrees). A default model of Strecha fountain keeps every photo under 0.16°; a photo placed on
# a wrong pair is off by far more.
ROTATION_BOUND_DEG = 2.0
# A plausible camera, COLMAP's own bounds (IncrementalMapperOptions' min/max_focal_length_ratio
# and max_extra_param): focal length 0.1–10 × the photo's larger side, |extra parameters| ≤ 1. A
# relaxed mapper on a thin graph can refine a camera to a focal length of 10⁶ px or below zero, and
# the mapper keeps such photos when it cannot do better.
CAMERA_BOUNDS = (0.1, 10.0, 1.0)
# A relaxed model may not be worse than the scene's default model by more than this: mean
# reprojection error ≤ REPROJ_SLACK × the default's (+ 0.05 px), mean track length ≥
# TRACK_SLACK × the default's.
REPROJ_SLACK = 1.10
TRACK_SLACK = 0.90


def relaxed_start(thresholds: tuple[int, float, float]) -> tuple[int, float, float]:
    """The start criteria one step looser: half the inliers and angle, forward motion admitted."""
    from .database import MIN_TIE_INLIERS  # noqa: PLC0415

    inl, angle, _fwd = thresholds
    return (max(MIN_TIE_INLIERS, inl // 2), max(1.0, angle / 2), 1.0)


def should_relax(mode: str, comp: Component) -> bool:
    """``auto``: relax (once) a component whose default mapping could not start (no model of ≥ 3
    photos), or that stalled in a round that gave it new pairs (``comp.stalled``). Not one that
    merely ran out of pairs or budget: lowering floors there only adds risk."""
    if mode != "auto" or comp.relaxed or comp.relax_refused:
        return False
    return not comp.started() or comp.stalled


def _angle_deg(r: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(r)) - 1.0) / 2.0))))


def rotation_errors(model: Any, rotations: dict[tuple[str, str], np.ndarray]) -> dict[str, list[float]]:
    """``{photo: [degrees]}``: for each verified pair of registered photos, the angle between the
    model's relative rotation and the two-view geometry's."""
    pose = {img.name: np.asarray(img.cam_from_world().rotation.matrix())
            for img in model.images.values() if img.has_pose}
    out: dict[str, list[float]] = {}
    for (a, b), r_ab in rotations.items():
        if a in pose and b in pose:
            err = _angle_deg(pose[b] @ pose[a].T @ r_ab.T)
            out.setdefault(a, []).append(err)
            out.setdefault(b, []).append(err)
    return out


def degenerate_camera(model: Any) -> Optional[str]:
    """Why the first registered photo (by name) whose camera is implausible fails, or None."""
    for img in sorted((i for i in model.images.values() if i.has_pose), key=lambda i: i.name):
        cam = model.cameras[img.camera_id]
        if cam.has_bogus_params(*CAMERA_BOUNDS):
            return (f"{img.name}'s camera is degenerate (focal length {cam.mean_focal_length():.0f} px, "
                    f"extra parameters {[round(float(x), 3) for x in cam.params[3:]]}, for a "
                    f"{cam.width} × {cam.height} photo)")
    return None


def check(model: Any, reference: Optional[Any], evidence: Callable[[Any], dict]) -> Optional[str]:
    """None when the relaxed ``model`` may be kept; else why not. ``reference`` is the scene's
    default model (None when the default mapping made none); ``evidence(model)`` gives the
    verified pairs' relative rotations with the model's cameras (so the cameras come first)."""
    bad = degenerate_camera(model)
    if bad is not None:
        return bad
    errs = rotation_errors(model, evidence(model))
    worst = max(((float(np.median(v)), k) for k, v in errs.items()), default=None)
    if worst is not None and worst[0] > ROTATION_BOUND_DEG:
        return (f"{worst[1]}'s rotations disagree with its verified pairs by {worst[0]:.1f}° "
                f"(median; bound {ROTATION_BOUND_DEG}°)")
    if reference is not None and reference.num_reg_images() >= 2:
        e, e0 = model.compute_mean_reprojection_error(), reference.compute_mean_reprojection_error()
        if e > REPROJ_SLACK * e0 + 0.05:
            return f"mean reprojection error {e:.2f} px against the default model's {e0:.2f} px"
        t, t0 = model.compute_mean_track_length(), reference.compute_mean_track_length()
        if t < TRACK_SLACK * t0:
            return f"mean track length {t:.2f} against the default model's {t0:.2f}"
    return None


def per_image_reprojection(model: Any) -> dict[str, float]:
    """Each registered photo's mean reprojection error (px) over the points it observes: its
    observations projected through its own pose and camera (not the tracks' mean errors, which
    share one photo's error with every other photo of the track)."""
    out: dict[str, float] = {}
    for img in model.images.values():
        if not img.has_pose:
            continue
        obs = img.get_observation_points2D()
        if len(obs) == 0:
            continue
        xy = np.array([p.xy for p in obs], dtype=np.float64)
        xyz = np.array([model.points3D[p.point3D_id].xyz for p in obs], dtype=np.float64)
        m = np.asarray(img.cam_from_world().matrix())
        cam = xyz @ m[:, :3].T + m[:, 3]
        proj = np.asarray(model.cameras[img.camera_id].img_from_cam(cam, check_cheirality=False))
        out[img.name] = round(float(np.mean(np.linalg.norm(proj - xy, axis=1))), 4)
    return out
