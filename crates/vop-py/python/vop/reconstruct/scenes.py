"""vop's scenes (the ``--scenes`` labels) as the components the mapper works on, one model each."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

# COLMAP's relaxation steps of its start criteria (inliers, angle): the report's `relaxation`
# indexes them (vop_graph's `InitCriteria::relaxed`).
RELAXATION = [(100, 16.0), (50, 16.0), (50, 8.0), (25, 8.0), (25, 4.0)]
# COLMAP's default start criteria: init_min_num_inliers, init_min_tri_angle, init_max_forward_motion.
DEFAULT_START = (100, 16.0, 0.95)


@dataclass
class Component:
    """One scene: its photos, vop's start for it, and the models the mapper made of it (largest
    first; ``models[0]`` is the scene's model)."""

    scene: int
    images: list[str]
    init_pair: Optional[tuple[str, str]] = None
    thresholds: tuple[int, float, float] = DEFAULT_START
    # The start criteria vop chose (``thresholds`` relaxes from them).
    start_thresholds: tuple[int, float, float] = DEFAULT_START
    models: list[Any] = field(default_factory=list)
    # The mapper's registration and triangulation thresholds relaxed (once).
    relaxed: bool = False
    # Why not, when a relaxed model failed the check (its default model was kept).
    relax_refused: Optional[str] = None
    # Relaxed models the check refused whole so far (a later round may try another seed).
    refused: int = 0
    # {photo: why}: photos a relaxed model placed and the check deregistered (relax.vet).
    left_out: dict[str, str] = field(default_factory=dict)
    # The last round gave it new pairs and did not grow its model.
    stalled: bool = False
    # Rounds in a row, since the relaxation, that did not grow it.
    no_growth: int = 0
    # {photo: (run, round, relaxed)}: the call and round whose mapping first registered it.
    registered_in: dict[str, tuple[int, int, bool]] = field(default_factory=dict)
    # The model of its default mapping (the relaxed model's reference in the check).
    default_model: Any = None

    def registered(self) -> set[str]:
        if not self.models:
            return set()
        return {img.name for img in self.models[0].images.values() if img.has_pose}

    def started(self) -> bool:
        """Whether the mapper made a start that grew: a model of ≥ 3 photos (or the whole scene)."""
        return len(self.registered()) >= min(3, len(self.images))

    def stop_relaxing(self, reason: Optional[str]) -> None:
        """A relaxed model was refused for good: back to the default floors and vop's start."""
        self.relax_refused, self.relaxed, self.thresholds = reason, False, self.start_thresholds

    def note_registrations(self, run: int, r: int) -> None:
        for name in sorted(self.registered()):
            self.registered_in.setdefault(name, (run, r, self.relaxed))


def components(scenes: dict[str, Optional[str]], report: dict) -> list[Component]:
    """One component per scene label (``scene_K``; outliers, below ``scene_min_size``, are not
    mapped), scene 0 first, each with the initial pair and start criteria the report gives it."""
    # The report's order (vop's content order), not names, orders each scene's photos.
    order = {n: i for i, n in enumerate(n for s in report.get("scenes", []) for n in s["images"])}
    by_scene: dict[int, list[str]] = {}
    for name, label in sorted(scenes.items(), key=lambda t: (order.get(t[0], len(order)), t[0])):
        if label:
            by_scene.setdefault(int(label.rsplit("_", 1)[1]), []).append(name)
    inits = {i["first_image"]: i for i in report.get("initial_pairs", [])}
    out = []
    for k in sorted(by_scene):
        imgs = by_scene[k]
        init = next((inits[n] for n in imgs if n in inits), None)
        pair, thr = None, DEFAULT_START
        if init is not None:
            if init.get("pair"):
                pair = tuple(init["pair"])
                thr = (*RELAXATION[min(int(init.get("relaxation") or 0), len(RELAXATION) - 1)], DEFAULT_START[2])
            hint = init.get("mapper_hint")
            if hint:
                thr = (int(hint["init_min_num_inliers"]), float(hint["init_min_tri_angle"]),
                       float(hint["init_max_forward_motion"]))
        out.append(Component(k, imgs, pair, thr, thr))  # type: ignore[arg-type]
    return out
