"""Relaxed mapping, and the check a relaxed model must pass to be kept.

What stalls a forward-moving or small-baseline scene is not a missing pair but COLMAP's
registration and triangulation floors (30 inliers, ratio 0.25, 1.5°): measured on opensfm_lund,
the defaults stall at the same photo whatever pairs are added, and :data:`RELAXED` registers the
street. Looser floors can also admit a wrong pose, so a relaxed model is checked against vop's own
evidence before it replaces a default one (:func:`vet`)."""

from __future__ import annotations

import math
from typing import Any, Callable, Optional

import numpy as np

from .. import _native
from .database import MIN_TIE_INLIERS
from .scenes import Component

# The mapper's registration and triangulation thresholds once relaxed (COLMAP's defaults: 30
# inliers, ratio 0.25, 1.5°, 1.5°): the numbers `vop pairs` prints for a forward scene, from Rust
# (vop_export::mapper::FORWARD_REGISTRATION), so they are written once.
RELAXED: dict[str, float] = dict(_native.FORWARD_REGISTRATION)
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
    inl, angle, _fwd = thresholds
    return (max(MIN_TIE_INLIERS, inl // 2), max(1.0, angle / 2), 1.0)


def should_relax(mode: str, comp: Component, blocked: bool = False) -> bool:
    """``auto``: relax (once) a component whose default mapping could not start (no model of ≥ 3
    photos), that stalled in a round that gave it new pairs (``comp.stalled``), or that is
    ``blocked``: photos it left out hold verified pairs to its model and no new pair comes for them
    (the evidence is there, the default floors refuse it). Not one whose missing photos merely have
    no verified pair: lowering floors there only adds risk."""
    if mode != "auto" or comp.relaxed or comp.relax_refused:
        return False
    return not comp.started() or comp.stalled or blocked


def tied_out(comp: Component, verified: dict[str, dict[str, int]]) -> list[str]:
    """The photos ``comp``'s model left out that hold a verified pair to a registered photo."""
    reg = comp.registered()
    return [n for n in comp.images if n not in reg and reg.intersection(verified.get(n, {}))]


def _angle_deg(r: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, (float(np.trace(r)) - 1.0) / 2.0))))


def _rotations(model: Any, names: Optional[set[str]] = None) -> dict[str, np.ndarray]:
    """``{photo: R}``, camera from world, of the registered photos (of ``names``, when given)."""
    return {img.name: np.asarray(img.cam_from_world().rotation.matrix()) for img in model.images.values()
            if img.has_pose and (names is None or img.name in names)}


def rotation_errors(model: Any, rotations: dict[tuple[str, str], np.ndarray]) -> dict[str, list[float]]:
    """``{photo: [degrees]}``: for each verified pair of registered photos, the angle between the
    model's relative rotation and the two-view geometry's."""
    pose = _rotations(model)
    out: dict[str, list[float]] = {}
    for (a, b), r_ab in rotations.items():
        if a in pose and b in pose:
            err = _angle_deg(pose[b] @ pose[a].T @ r_ab.T)
            out.setdefault(a, []).append(err)
            out.setdefault(b, []).append(err)
    return out


def _degenerate(model: Any) -> Optional[tuple[str, str]]:
    """(photo, why) of the first registered photo (by name) whose camera is implausible."""
    for img in sorted((i for i in model.images.values() if i.has_pose), key=lambda i: i.name):
        cam = model.cameras[img.camera_id]
        if cam.has_bogus_params(*CAMERA_BOUNDS):
            return img.name, (f"{img.name}'s camera is degenerate (focal length {cam.mean_focal_length():.0f} px, "
                              f"extra parameters {[round(float(x), 3) for x in cam.params[3:]]}, for a "
                              f"{cam.width} × {cam.height} photo)")
    return None


def _disagreeing(model: Any, rotations: dict[tuple[str, str], np.ndarray],
                 among: Optional[set[str]] = None) -> Optional[tuple[str, str]]:
    """(photo, why) of the photo (of ``among``, default all) whose rotations disagree most with
    its verified pairs, when that median is over the bound."""
    errs = rotation_errors(model, rotations)
    worst = max(((float(np.median(v)), k) for k, v in errs.items() if among is None or k in among), default=None)
    if worst is None or worst[0] <= ROTATION_BOUND_DEG:
        return None
    return worst[1], (f"{worst[1]}'s rotations disagree with its verified pairs by {worst[0]:.1f}° "
                      f"(median; bound {ROTATION_BOUND_DEG}°)")


def _moved(model: Any, reference: Any, names: set[str], rotations: dict[tuple[str, str], np.ndarray],
           before: Callable[[], dict[tuple[str, str], np.ndarray]]) -> Optional[tuple[str, str]]:
    """(photo, why) of the photo of ``names`` that turned most between ``reference`` and
    ``model`` (the median change of its rotations relative to the others of ``names``; no
    alignment needed) **and** disagrees with its verified pairs in ``model`` (``rotations``) more
    than in ``reference`` (``before()``, read only once a photo turned) and over the bound. A
    default photo that turned towards its pairs is not held against the relaxed model: when the
    two models differ, the verified two-view geometries decide."""
    now, then = _rotations(model, names), _rotations(reference, names)
    both = sorted(set(now) & set(then))
    change: dict[str, list[float]] = {}
    for i, a in enumerate(both):
        for b in both[i + 1:]:
            d = _angle_deg((now[b] @ now[a].T) @ (then[b] @ then[a].T).T)
            change.setdefault(a, []).append(d)
            change.setdefault(b, []).append(d)
    turned = [(t, k) for t, k in sorted(((float(np.median(v)), k) for k, v in change.items()), reverse=True)
              if t > ROTATION_BOUND_DEG]
    if not turned:
        return None
    errs, errs_before = rotation_errors(model, rotations), rotation_errors(reference, before())
    for turn, name in turned:
        off = float(np.median(errs[name])) if errs.get(name) else 0.0
        was = float(np.median(errs_before[name])) if errs_before.get(name) else 0.0
        if off > ROTATION_BOUND_DEG and off > was:
            return name, (f"{name}, placed by the default model, turned by {turn:.1f}° relative to its other "
                          f"photos and disagrees with its verified pairs by {off:.1f}° (was {was:.1f}°; "
                          f"medians; bound {ROTATION_BOUND_DEG}°)")
    return None


def _without(model: Any, name: str) -> Any:
    """A copy of ``model`` with photo ``name`` deregistered (its observations dropped)."""
    out = type(model)(model)
    img = next(i for i in out.images.values() if i.name == name)
    out.deregister_frame(img.frame_id)
    return out


def vet(model: Any, reference: Optional[Any], evidence: Callable[[Any], dict],
        strict: bool = False) -> tuple[Optional[Any], dict[str, str], Optional[str]]:
    """A relaxed ``model`` checked against vop's own evidence: ``(model to keep or None, {photo
    left out: why}, why refused)``.

    A photo new to the model (not in ``reference``, the scene's default model) whose camera is
    degenerate, or whose rotations disagree with its verified pairs (``evidence(model)``: relative
    rotations decomposed with the model's cameras) by more than :data:`ROTATION_BOUND_DEG`, is
    deregistered, the worst first, one at a time. The photos ``reference`` placed are held to it:
    relaxation may add photos, not turn those away from their verified pairs (:func:`_moved`) nor
    degenerate their cameras; a photo that does refuses the whole model, as do more than a third
    of the photos failing, and a reprojection error or track length worse than ``reference``'s.
    ``strict``: every photo is held to its verified pairs and none is left out (:func:`check`)."""
    held = set() if reference is None else {i.name for i in reference.images.values() if i.has_pose}
    rotations = evidence(model)
    first = model.num_reg_images()
    left: dict[str, str] = {}
    while True:
        bad = _degenerate(model)
        if bad is None:
            bad = _disagreeing(model, rotations, among=None if strict else
                               {i.name for i in model.images.values() if i.name not in held})
        if bad is None:
            break
        name, why = bad
        if strict or name in held:
            return None, left, why
        model, left[name] = _without(model, name), why
        if 3 * len(left) > first:
            # So many photos disagree that the model, not the photos, is what is wrong.
            return None, left, f"{len(left)} of its {first} photos fail: {why}"
    if reference is not None and reference.num_reg_images() >= 2:
        moved = _moved(model, reference, held, rotations, lambda: evidence(reference))
        if moved is not None:
            return None, left, moved[1]
        # On the photos both models hold: the new photos answer to their pairs above, and a
        # forward street's new photos have low-angle points that raise a whole-model mean
        # (lund, seed 3: 0.70 px against 0.57 px) without anything being wrong.
        both = held if strict else held & {i.name for i in model.images.values() if i.has_pose}
        e, e0 = _mean_reprojection(model, both), _mean_reprojection(reference, both)
        if e > REPROJ_SLACK * e0 + 0.05:
            return None, left, (f"mean reprojection error {e:.2f} px against the default model's {e0:.2f} px "
                                f"(the {len(both)} photos it placed)")
        t, t0 = model.compute_mean_track_length(), reference.compute_mean_track_length()
        if t < TRACK_SLACK * t0:
            return None, left, f"mean track length {t:.2f} against the default model's {t0:.2f}"
    return model, left, None


def _mean_reprojection(model: Any, names: set[str]) -> float:
    """The mean over the photos ``names`` of each one's reprojection error (px), or the model's
    mean over all observations where it holds no points to project (a summary, as in tests)."""
    if not hasattr(model, "points3D"):
        return float(model.compute_mean_reprojection_error())
    per = per_image_reprojection(model)
    vals = [per[n] for n in names if n in per]
    return float(np.mean(vals)) if vals else float(model.compute_mean_reprojection_error())


def check(model: Any, reference: Optional[Any], evidence: Callable[[Any], dict]) -> Optional[str]:
    """Why ``model`` fails :func:`vet` strictly (every photo held to its verified pairs, nothing
    left out), or None."""
    return vet(model, reference, evidence, strict=True)[2]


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
