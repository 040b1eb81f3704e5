"""One :func:`vop.reconstruct` call: plan it against the output folder's state, then map (a fresh
start, or photos added to the models already there), close the loop, and publish."""

from __future__ import annotations

import logging
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

from .. import api
from . import output, relax, rounds, state
from .colmap import Colmap, quiet_glog
from .database import Database, copy_database, verified_graph
from .scenes import DEFAULT_START, Component, components
from .settings import PathLike, Settings, check, error

# Rounds without growth after which a relaxed scene is left as it is.
PATIENCE = 2
# A from-scratch re-map of a relaxed scene is tried only while its model holds under half its
# photos, or the scene is small: the 363-photo turntable took ~10 min per mapping and a scratch
# re-map gave it nothing (239 against 239). A stated rule, not measured at every size.
SCRATCH_MAX_PHOTOS = 64
# `vop pairs` keywords the call sets itself.
_OWNED_PAIRS = {"out", "database", "report", "save_candidates", "scenes", "colmap_db", "image_dir"}


@dataclass
class ReconstructResult:
    """Scene K's model (``OUTPUT/sparse/K``) for every scene the mapper could start, and how the
    call came to it."""

    output: Path
    #: ``{K: pycolmap.Reconstruction}``: one model per scene of vop's graph, no photo in two.
    scenes: dict[int, Any]
    #: The photos of each scene, scene order.
    components: list[list[str]]
    matched_pairs: int
    #: What each round of the loop did (``reconstruct.json``'s ``rounds`` of this call).
    rounds: list[dict]
    #: ``reconstruct.json`` as written.
    report: dict = field(repr=False)
    #: What this call did: ``"fresh"``, ``"add"`` (photos added to the models there) or
    #: ``"same"`` (nothing changed: nothing computed).
    did: str = "fresh"

    @property
    def reconstructions(self) -> list[Any]:
        """The scenes' models, scene order (largest scene first)."""
        return [self.scenes[k] for k in sorted(self.scenes)]

    @property
    def registered(self) -> int:
        """Photos registered over all scenes (each in exactly one model)."""
        return sum(m.num_reg_images() for m in self.scenes.values())


def _pycolmap():
    try:
        import pycolmap  # noqa: PLC0415
    except ImportError as e:
        raise error("vop.reconstruct needs pycolmap: pip install 'vop-sfm[colmap]'") from e
    return pycolmap


def _round_seed(seed: int, r: int) -> int:
    """The mapper seed of round ``r``'s from-scratch re-map (round 0 maps with ``seed`` itself)."""
    return (seed * 1_000_003 + r * 7_919) % (2**31 - 1)


def _scratch_pays(comp: Component) -> bool:
    return len(comp.images) <= SCRATCH_MAX_PHOTOS or 2 * len(comp.registered()) < len(comp.images)


class _Call:
    """The state one call threads through its stages."""

    def __init__(self, pycolmap, settings: Settings, images: Path, out: Path, threads: int, device: str,
                 quiet: bool, log: logging.Logger, progress, logger, keep_partial: bool):
        self.pc = pycolmap
        self.s = settings
        self.images = images
        self.out = out
        self.work = out / "vop"
        self.db = out / "database.db"
        self.dbv = Database(pycolmap, self.db)
        self.threads = threads
        self.quiet = quiet
        self.log = log
        self.logger = logger
        self.progress = progress
        self.keep_partial = keep_partial
        self.colmap = Colmap(pycolmap, settings, images, self.db, threads, device, progress)
        self.rounds: list[dict] = []
        self.room = 0
        self.run_index = 1
        self.first_seconds = 0.0
        self.vop_pair_count = 0

    # -- vop's pairs and COLMAP's matches --------------------------------------------------------

    def vop_pairs(self):
        self.work.mkdir(parents=True, exist_ok=True)
        opts = dict(self.s.pairs_options)
        if self.s.matcher == "vop":
            opts["database"] = str(self.db)
        res = api.pairs(self.images, self.work / "pairs.txt", top_k=self.s.top_k, seed=self.s.seed,
                         threads=self.threads, quiet=self.quiet, logger=self.logger, progress=self.progress,
                         report=self.work / "report.json", save_candidates=str(self.work / "candidates.txt"),
                         **opts)
        self.vop_pair_count = len(res.pairs)
        return res

    def extract_missing(self, photos) -> list[str]:
        have = self.dbv.with_features()
        todo = [n for n in sorted(photos) if n not in have]
        if todo:
            self.log.info("SIFT for %d photos", len(todo))
            self.colmap.extract(todo)
        return todo

    def match(self, pairs: list[tuple[str, str]], name: str) -> None:
        if not pairs:
            return
        from .. import _native  # noqa: PLC0415

        names = sorted({n for p in pairs for n in p})
        at = {n: i for i, n in enumerate(names)}
        path = self.work / name
        _native.write_pairs(str(path), names, [(at[a], at[b]) for a, b in pairs], "colmap")
        self.colmap.match(path)

    # -- mapping ---------------------------------------------------------------------------------

    def _adopt(self, comp: Component, candidates: list[list[Any]]) -> bool:
        """Takes the largest candidate model that registers more than ``comp``'s; with relaxed
        floors, the largest that passes :func:`relax.vet` (the continued model, whose held photos
        keep their refined cameras, may pass where a from-scratch one does not). Returns whether
        the scene's model changed."""
        have = comp.models[0].num_reg_images() if comp.models else 0
        ranked = sorted((m for m in candidates if m and m[0].num_reg_images() > have),
                        key=lambda m: -m[0].num_reg_images())
        if not ranked:
            return False
        if not comp.relaxed:
            comp.models = ranked[0]
            return True
        reason = None
        for models in ranked:
            kept, reason = self._vet(comp, models[0], comp.default_model)
            if kept is not None:
                if kept.num_reg_images() <= have:
                    return False
                comp.models = [kept, *models[1:]]
                return True
        comp.refused += 1
        if comp.refused < PATIENCE and _scratch_pays(comp):
            # The threaded mapper is random: the next round maps the scene again from scratch
            # with another seed, and the check judges that model afresh.
            self.log.info("scene %d: another relaxed mapping next round", comp.scene)
            return False
        comp.stop_relaxing(reason)  # the scene keeps its default model
        return False

    def _vet(self, comp: Component, model: Any, reference: Optional[Any]) -> tuple[Optional[Any], Optional[str]]:
        """:func:`relax.vet` of a relaxed model, logged and noted on ``comp``: (the model with its
        disagreeing photos left out, or None; why it was refused)."""
        kept, left, reason = relax.vet(model, reference, self.dbv.relative_rotations)
        for name, why in left.items():
            self.log.warning("scene %d: relaxed model: %s left out: %s", comp.scene, name, why)
        if kept is not None:
            comp.left_out.update(left)
        else:
            self.log.warning("scene %d: relaxed model refused: %s", comp.scene, reason)
        return kept, reason

    def publish(self, comp: Component, r: int) -> None:
        comp.note_registrations(self.run_index, r)
        output.publish(self.out, comp.scene, comp.models[0])

    def first_mapping(self, comps: list[Component], ids, starts: Optional[dict[int, Any]] = None) -> None:
        """Round 0: every scene mapped (from scratch, or continuing ``starts[K]`` with its poses
        kept), each published as soon as it is done."""
        t = time.time()
        for comp in comps:
            start = (starts or {}).get(comp.scene)
            if self.s.relax == "always" and self.s.mapper == "incremental" and not comp.relaxed:
                comp.relaxed = True
                comp.thresholds = relax.relaxed_start(comp.thresholds)
            models = self.colmap.map(comp, ids, self.work / f"scene_{comp.scene}", self.s.seed, start=start,
                                     fix_existing=start is not None)
            if comp.relaxed and models:
                kept, reason = self._vet(comp, models[0], start)
                if kept is not None:
                    models = [kept, *models[1:]]
                else:
                    comp.stop_relaxing(reason)
                    models = self.colmap.map(comp, ids, self.work / f"scene_{comp.scene}", self.s.seed,
                                             start=start, fix_existing=start is not None)
            if models and (start is None or models[0].num_reg_images() >= start.num_reg_images()):
                comp.models = models
            if not comp.relaxed:
                comp.default_model = comp.models[0] if comp.models else None
            if comp.models:
                self.publish(comp, 0)
            self.log.info("scene %d: %d of %d registered", comp.scene, len(comp.registered()), len(comp.images))
        self.first_seconds = round(time.time() - t, 2)

    def loop(self, comps: list[Component], ids, targets: Optional[set[str]] = None) -> None:
        """The closed loop: pairs that tie the photos the mapper left out (``targets`` only, when
        given) to what is registered, the mapper continued on them, relaxation where it stalls."""
        cands = rounds.read_candidates(self.work / "candidates.txt")
        incremental = self.s.mapper == "incremental"
        for r in range(1, self.s.max_rounds + 1):
            t = time.time()
            geo = self.dbv.geometries()
            matched, verified = set(geo), verified_graph(geo)
            wanted: dict[int, list[tuple[str, str]]] = {}
            open_ = []
            for k, comp in enumerate(comps):
                reg = comp.registered()
                missing = [n for n in comp.images if n not in reg and (targets is None or n in targets)]
                if not missing:
                    continue
                open_.append(k)
                w = rounds.wishes(comp, cands, verified, matched, self.s.pairs_per_round, only=set(missing))
                if w:
                    wanted[k] = w
            if not open_:
                break
            chosen = rounds.share(wanted, self.room)
            taken = set(chosen)
            gets = {k for k in wanted if taken.intersection(wanted[k])}
            # A component that gets no pair this round but left out photos with verified pairs to
            # its model is blocked by the mapper's floors, not by missing evidence.
            blocked = {k for k in open_ if k not in gets and relax.tied_out(comps[k], verified)}
            relax_now = {k for k in open_ if incremental and relax.should_relax(self.s.relax, comps[k], k in blocked)}
            retry = {k for k in open_ if k not in relax_now and comps[k].relaxed and comps[k].no_growth < PATIENCE
                     and _scratch_pays(comps[k])}
            if not chosen and not relax_now and not retry:
                break
            self.room -= len(chosen)
            before = sum(len(c.registered()) for c in comps)
            self.match(chosen, f"round_{r}_pairs.txt")
            per_comp = []
            for k in sorted(gets | relax_now | retry):
                comp = comps[k]
                prev, started = len(comp.registered()), comp.started()
                if k in relax_now:
                    comp.default_model = comp.models[0] if comp.models else None
                    comp.relaxed = True
                    comp.thresholds = relax.relaxed_start(comp.thresholds)
                elif not started:
                    # No start that grew: the new pairs offer wider baselines, and the start
                    # criteria relax one more step (COLMAP's own relaxation never admits forward
                    # motion). One step per round, the relaxation's round included.
                    comp.thresholds = relax.relaxed_start(comp.thresholds)
                work = self.work / f"scene_{comp.scene}"
                candidates = []
                if started:
                    cont = self.colmap.map(comp, ids, work, self.s.seed, start=comp.models[0],
                                           fix_existing=targets is not None)
                    candidates.append(sorted(cont + comp.models[1:], key=lambda m: -m.num_reg_images()))
                # From scratch only where no poses are to be kept: photos added later join the
                # models as they are (the old poses fixed), never a re-map.
                if not started or (comp.relaxed and targets is None and _scratch_pays(comp)):
                    candidates.append(self.colmap.map(comp, ids, work, _round_seed(self.s.seed, r)))
                if self._adopt(comp, candidates):
                    self.publish(comp, r)
                grew = len(comp.registered()) > prev
                comp.stalled = not grew and k in gets
                comp.no_growth = comp.no_growth + 1 if not grew and comp.relaxed else 0
                per_comp.append({"scene": comp.scene, "size": len(comp.images),
                                 "pairs_added": len(taken.intersection(wanted.get(k, []))),
                                 "relaxed": k in relax_now, "registered_before": prev,
                                 "registered_after": len(comp.registered())})
            after = sum(len(c.registered()) for c in comps)
            self.rounds.append({"round": r, "pairs_added": len(chosen), "pairs": [list(p) for p in chosen],
                                "registered_before": before, "registered_after": after, "components": per_comp,
                                "seconds": round(time.time() - t, 2)})
            self.log.info("round %d: %d pairs, %d relaxed, %d → %d registered", r, len(chosen), len(relax_now),
                          before, after)


def _clear(out: Path) -> None:
    """What an earlier call wrote (``overwrite=True``)."""
    for name in ("sparse", "partial", "vop"):
        shutil.rmtree(out / name, ignore_errors=True)
    for name in ("database.db", "database.db-wal", "database.db-shm", "reconstruct.json", "scenes.csv", "pairs.txt"):
        (out / name).unlink(missing_ok=True)


def _load_models(pycolmap, out: Path, previous: dict) -> dict[int, Any]:
    models = {}
    for sc in previous.get("scenes", []):
        path = out / "sparse" / str(sc["scene"])
        if sc.get("registered"):
            if not path.is_dir():
                raise error(f"{path}: missing (reconstruct.json lists it); pass overwrite=True to start over")
            models[int(sc["scene"])] = pycolmap.Reconstruction(str(path))
    return models


def _components_from_state(previous: dict, models: dict[int, Any]) -> list[Component]:
    comps = []
    for sc in previous.get("scenes", []):
        k = int(sc["scene"])
        start = tuple(sc.get("start_thresholds") or DEFAULT_START)
        comp = Component(k, list(sc["images"]), tuple(sc["init_pair"]) if sc.get("init_pair") else None,
                         tuple(sc.get("thresholds") or start), start)  # type: ignore[arg-type]
        comp.relaxed = bool(sc.get("relaxed"))
        for name, info in previous.get("photos", {}).items():
            if info.get("scene") == k and info.get("round") is not None:
                comp.registered_in[name] = (int(info["run"]), int(info["round"]), bool(info["relaxed"]))
        comp.relax_refused = sc.get("relax_refused")
        comp.left_out = dict(sc.get("left_out") or {})
        if k in models:
            comp.models = [models[k]]
            comp.default_model = None if comp.relaxed else models[k]
        comps.append(comp)
    return comps


def _assign_new(comps: list[Component], new: list[str], verified: dict[str, dict[str, int]],
                next_scene: int, min_size: int = 3) -> list[Component]:
    """Each new photo joins the scene of its strongest verified partner among registered photos
    (transitively through other new photos); new photos tied to no scene form new scenes when
    ≥ ``min_size`` of them are verified together. Returns the new scenes."""
    owner = {n: c for c in comps for n in c.registered()}
    left = set(new)
    changed = True
    while changed:
        changed = False
        for n in sorted(left):
            best = max(((w, p) for p, w in verified.get(n, {}).items() if p in owner), default=None)
            if best is not None:
                owner[n] = owner[best[1]]
                owner[n].images.append(n)
                left.discard(n)
                changed = True
    fresh: list[Component] = []
    while left:
        seed_photo = min(left)
        group, stack = {seed_photo}, [seed_photo]
        while stack:
            for p in verified.get(stack.pop(), {}):
                if p in left and p not in group:
                    group.add(p)
                    stack.append(p)
        left -= group
        if len(group) >= min_size:
            fresh.append(Component(next_scene + len(fresh), sorted(group)))
    return fresh


def reconstruct(
    images: PathLike,
    output_dir: PathLike,
    *,
    seed: int = 0,
    matcher: str = "colmap",
    mapper: str = "incremental",
    relax: str = "auto",
    threads: int = 0,
    device: str = "auto",
    database: Optional[PathLike] = None,
    max_features: int = 8192,
    top_k: int = 10,
    max_rounds: int = 6,
    pairs_per_round: int = 2,
    max_pairs_per_image: float = 3.0,
    camera_model: Optional[str] = None,
    single_camera: bool = False,
    mapper_options: Any = None,
    overwrite: bool = False,
    keep_work: bool = False,
    keep_partial: bool = False,
    quiet: bool = True,
    logger: Optional[logging.Logger] = None,
    progress: Optional[Callable[..., Any]] = None,
    **pairs_options: Any,
) -> ReconstructResult:
    """Images → one COLMAP model per scene under ``output_dir``: ``sparse/K`` (scene K of vop's
    graph, largest first), ``database.db``, ``pairs.txt`` (every pair matched), ``scenes.csv``
    and ``reconstruct.json`` (the state, and per photo its scene, round and reprojection error).

    Calling again on the same folder: same photos and settings compute nothing; photos added to
    the folder are extracted, paired and matched alone and registered into the existing models
    (their poses kept); changed settings, or photos removed or modified, are refused unless
    ``overwrite=True``. Every model is written to a temporary folder and renamed into place as
    soon as it changes, so a stop at any moment leaves the models finished so far.

    ``matcher="colmap"``: COLMAP's SIFT (``max_features``, ``camera_model``, ``single_camera``)
    matched on vop's pairs; ``"vop"``: vop's own verified matches (``vop pairs --database``).
    ``mapper="incremental"`` (continued round after round) or ``"global"`` (GLOMAP, re-run per
    round). ``relax``: ``"auto"`` lowers the mapper's registration and triangulation floors once
    for a scene that cannot start or stalls with new pairs, ``"never"``, or ``"always"``; a
    relaxed model is kept only if its rotations agree with the verified two-view geometries and
    its reprojection error and track length are not worse than the default model's.
    ``mapper_options``: pycolmap's options object of the mapper, or a dict (nested or dotted
    keys); the user's values win over vop's per-scene start. ``database``: a COLMAP database to
    start from (your own extraction), copied with SQLite's backup API and never modified.
    ``threads=0`` uses every core (COLMAP's mapper is reproducible on 1 only). Every other
    keyword is a ``vop pairs`` flag (``gps="off"``, ``min_inliers=30``, …).

    The loop spends at most ``pairs_per_round`` new pairs per unregistered photo and round, for at
    most ``max_rounds`` rounds, and never lets the matched pairs exceed ``max_pairs_per_image`` ×
    photos (of the call: the added photos when adding)."""
    pycolmap = _pycolmap()
    images, out = Path(images), Path(output_dir)
    owned = sorted(set(pairs_options) & _OWNED_PAIRS)
    if owned:
        raise error(f"{', '.join(owned)}: set by vop.reconstruct itself, not a keyword of it")
    settings = check(pycolmap, seed=seed, matcher=matcher, mapper=mapper, relax=relax, max_features=max_features,
                     top_k=top_k, max_rounds=max_rounds, pairs_per_round=pairs_per_round,
                     max_pairs_per_image=max_pairs_per_image, camera_model=camera_model,
                     single_camera=single_camera, mapper_options=mapper_options, database=database,
                     device=device, threads=threads, pairs_options=pairs_options)
    threads = threads or os.cpu_count() or 1
    db = out / "database.db"
    if database is not None:
        if Path(database).resolve() == db.resolve():
            raise error(f"{os.fspath(database)}: pass a database outside the output folder {os.fspath(out)}; "
                        f"vop copies it to {os.fspath(db)} and never modifies yours")
        if matcher == "vop":
            raise error("database= starts from your COLMAP features: it needs matcher='colmap'")
    photos = state.list_photos(images)
    plan = state.plan(out, photos, settings, overwrite)
    if plan.kind == "fresh" and plan.previous is None and not overwrite and db.exists():
        raise error(f"{db}: exists, but no reconstruct.json says vop made it; pass it as database= "
                    "from another folder, or overwrite=True to start over")
    if plan.kind == "same":
        models = _load_models(pycolmap, out, plan.previous)
        return ReconstructResult(out, models, [sc["images"] for sc in plan.previous["scenes"]],
                                 int(plan.previous.get("matched_pairs", 0)), [], plan.previous, did="same")
    if plan.kind == "add" and (matcher != "colmap" or mapper != "incremental"):
        raise error(f"{len(plan.new)} photos were added: adding needs matcher='colmap' and mapper='incremental' "
                    "(continued models); pass overwrite=True to map all photos again")

    log = logger or logging.getLogger("vop.reconstruct")
    out.mkdir(parents=True, exist_ok=True)
    call = _Call(pycolmap, settings, images, out, threads, device, quiet, log, progress, logger, keep_partial)
    t0 = time.time()
    with quiet_glog(pycolmap, quiet):
        if plan.kind == "add":
            comps, labels = _add(call, plan, photos)
        else:
            comps, labels = _fresh(call, plan, photos, overwrite, database)
    result = _finish(call, plan, photos, comps, labels, time.time() - t0)
    if not keep_work:
        shutil.rmtree(call.work, ignore_errors=True)
    return result


def _fresh(call: _Call, plan: state.Plan, photos, overwrite: bool, database) -> tuple:
    s, out = call.s, call.out
    if overwrite:
        _clear(out)
    if s.matcher == "vop":
        for suffix in ("", "-wal", "-shm"):
            (out / f"database.db{suffix}").unlink(missing_ok=True)
    elif database is not None and not call.db.exists():
        copy_database(database, call.db)
    # The state first, marked incomplete: a stop from here on starts the next call over.
    state.write_json(out / "reconstruct.json", {"format": state.FORMAT, "version": state.VERSION, "complete": False,
                                                "fingerprint": state.fingerprint(s, photos)})
    res = call.vop_pairs()
    if s.matcher == "colmap":
        call.extract_missing(photos)
        call.colmap.match(call.work / "pairs.txt")
    ids = call.dbv.image_ids()
    comps = components(res.scenes, res.report)
    call.room = int(s.max_pairs_per_image * len(photos)) - len(call.dbv.geometries())
    call.first_mapping(comps, ids)
    call.loop(comps, ids)
    return comps, dict(res.scenes)


def _add(call: _Call, plan: state.Plan, photos) -> tuple:
    s, prev, new = call.s, plan.previous, plan.new
    call.run_index = int(prev.get("runs", 1)) + 1
    models = _load_models(call.pc, call.out, prev)
    comps = _components_from_state(prev, models)
    call.log.info("%d photos added: extracting and pairing them alone", len(new))
    call.extract_missing(new)
    res = call.vop_pairs()
    fresh_set = set(new)
    cands = rounds.read_candidates(call.work / "candidates.txt")
    first = [p for p in res.pairs if fresh_set.intersection(p)]
    for n in new:
        first += [(min(n, p), max(n, p)) for p, _ in cands.get(n, [])[: s.pairs_per_round + 1]]
    first = list(dict.fromkeys(tuple(sorted(p)) for p in first))
    matched = set(call.dbv.geometries())
    first = [p for p in first if p not in matched]
    call.match(first, "added_pairs.txt")
    verified = verified_graph(call.dbv.geometries())
    next_scene = max((c.scene for c in comps), default=-1) + 1
    new_scenes = _assign_new(comps, new, verified, next_scene)
    touched = [c for c in comps if fresh_set.intersection(c.images)] + new_scenes
    ids = call.dbv.image_ids()
    call.room = max(0, int(s.max_pairs_per_image * len(new)) - len(first))
    call.first_mapping(touched, ids, starts={c.scene: c.models[0] for c in touched if c.models})
    call.loop(touched, ids, targets=fresh_set)
    labels = {n: (info.get("scene_label") or None) for n, info in prev.get("photos", {}).items()}
    for c in comps + new_scenes:
        for n in c.images:
            labels[n] = f"scene_{c.scene}"
    for n in new:
        labels.setdefault(n, None)
    return comps + new_scenes, labels


def _finish(call: _Call, plan: state.Plan, photos, comps: list[Component], labels, seconds: float) -> ReconstructResult:
    out = call.out
    # Re-publish nothing: every scene's model was published when it changed. What remains:
    # other partial models on request, stale folders away, the labels, every pair matched.
    if call.keep_partial:
        for c in comps:
            output.publish_partial(out, c.scene, c.models[1:])
    output.remove_stale(out, {c.scene for c in comps if c.models}, call.keep_partial)
    output.write_scenes_csv(out / "scenes.csv", labels)
    geo = call.dbv.geometries()
    from .. import _native  # noqa: PLC0415

    names = sorted({n for p in geo for n in p})
    at = {n: i for i, n in enumerate(names)}
    _native.write_pairs(str(out / "pairs.txt"), names, [(at[a], at[b]) for a, b in sorted(geo)], "colmap")
    per_photo = {}
    for c in comps:
        err = relax.per_image_reprojection(c.models[0]) if c.models else {}
        reg = c.registered()
        for n in c.images:
            run, r, relaxed = c.registered_in.get(n, (None, None, False)) if n in reg else (None, None, False)
            per_photo[n] = {"scene": c.scene, "scene_label": labels.get(n), "model": f"sparse/{c.scene}" if n in reg else None,
                            "run": run, "round": r, "relaxed": relaxed, "reprojection_error": err.get(n),
                            "left_out": c.left_out.get(n) if n not in reg else None}
    for n in photos:
        per_photo.setdefault(n, {"scene": None, "scene_label": None, "model": None, "run": None, "round": None,
                                 "relaxed": False, "reprojection_error": None, "left_out": None})
    runs = list(plan.previous.get("run_log", [])) if plan.kind == "add" else []
    runs.append({"run": call.run_index, "kind": plan.kind, "photos_added": len(plan.new) if plan.kind == "add" else len(photos),
                 "seconds": round(seconds, 2), "first_mapping_seconds": call.first_seconds,
                 "rounds": call.rounds})
    summary = {
        "format": state.FORMAT, "version": state.VERSION, "complete": True,
        "fingerprint": state.fingerprint(call.s, photos), "runs": call.run_index,
        "images": len(photos), "matched_pairs": len(geo), "budget": int(call.s.max_pairs_per_image * len(photos)),
        "vop_pairs": call.vop_pair_count,
        "scenes": [{"scene": c.scene, "images": c.images, "size": len(c.images), "registered": len(c.registered()),
                    "model": f"sparse/{c.scene}" if c.models else None,
                    "other_models": [m.num_reg_images() for m in c.models[1:]],
                    "init_pair": list(c.init_pair) if c.init_pair else None,
                    "start_thresholds": list(c.start_thresholds), "thresholds": list(c.thresholds),
                    "relaxed": c.relaxed, "relax_refused": c.relax_refused,
                    "left_out": {n: why for n, why in c.left_out.items() if n not in c.registered()}} for c in comps],
        "photos": dict(sorted(per_photo.items())),
        "run_log": runs,
        "rounds": call.rounds,
    }
    state.write_json(out / "reconstruct.json", summary)
    return ReconstructResult(out, {c.scene: c.models[0] for c in comps if c.models}, [c.images for c in comps],
                             len(geo), call.rounds, summary, did=plan.kind)
