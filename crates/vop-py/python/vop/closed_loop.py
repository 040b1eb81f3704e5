"""Images → COLMAP models, with vop choosing what to match and closing the loop with the mapper.

vop's pairs give each scene a spanning forest plus a few loops (~2 pairs per photo). Where a scene is
weak (small baselines, few inliers, a forward-moving camera) COLMAP's incremental mapper can leave
photos out, or a whole scene, and which ones changes with its seed. :func:`reconstruct` maps every
component of vop's graph on its own, started from vop's initial pair, then asks the mapper what it
left out and matches, for exactly those photos, the next pairs that tie them to what is registered:

1. **transitive candidates**: registered photos that share a verified pair with one of the photo's
   own verified partners (evidence of overlap, and one hop further along the scene, so a wider
   baseline too);
2. **lower-ranked candidates** of the photo whose partner is registered;
3. for a component with no model at all, the 2-hop pairs of its strongest verified pairs (wider
   baselines for a start), and the mapper's start thresholds relaxed one step.

After each round the mapper continues from the existing model (``incremental_mapping`` with an input
reconstruction). A component the loop cannot grow with pairs (a round added nothing, no pair is
left to try, or its first model is a start of two photos that never grew) gets the mapper's start,
registration and triangulation thresholds relaxed once
(``_RELAXED``) and is mapped again, continued and from scratch, keeping the larger model: what
stalls a forward-moving street is points under 1.5° and poses under 30 inliers, not a missing pair.
A relaxed component that still misses photos is mapped again each round (continued, and from
scratch with a seed derived from the round's) until it fails to grow twice in a row. The loop stops
then, after ``max_rounds`` rounds, and spends pairs only while the matched pairs stay within
``max_pairs_per_image`` × photos.

Needs ``pycolmap`` (``pip install pycolmap``); COLMAP's two-view RANSAC and mapper are seeded from
``seed``. With more than one thread COLMAP's mapper is not reproducible run to run (its own
limitation); ``threads=1`` is.
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import sqlite3
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional, Union

log = logging.getLogger("vop.closed_loop")

PathLike = Union[str, "os.PathLike[str]"]

# COLMAP's pair id: image_id1 * 2147483647 + image_id2 with id1 < id2.
_PAIR_ID_BASE = 2147483647
# Two-view configurations without usable geometry (UNDEFINED, DEGENERATE, WATERMARK).
_BAD_CONFIGS = {0, 1, 7}
# Inliers for a verified pair to count as a tie (the builder's default `--min-inliers`).
_MIN_TIE_INLIERS = 15
# COLMAP's relaxation steps of its start criteria (inliers, angle): vop's `relaxation` indexes them.
_RELAXATION = [(100, 16.0), (50, 16.0), (50, 8.0), (25, 8.0), (25, 4.0)]
# Rounds without growth after which a relaxed component is left as it is.
_PATIENCE = 2


def _relaxed_start(thresholds: tuple[int, float, float]) -> tuple[int, float, float]:
    """The start criteria one step looser: half the inliers and angle, forward motion admitted."""
    inl, angle, _fwd = thresholds
    return (max(_MIN_TIE_INLIERS, inl // 2), max(1.0, angle / 2), 1.0)


def _round_seed(seed: int, r: int) -> int:
    """The mapper seed of round `r`'s fresh start (round 0 is `seed` itself)."""
    return (seed * 1_000_003 + r * 7_919) % (2**31 - 1)


# The mapper's registration and triangulation for a component the loop could not grow (COLMAP's
# defaults: 30 inliers, ratio 0.25, 1.5°, 1.5°). Measured on opensfm_lund (forward motion): the
# defaults stall at the same photo whatever pairs are added; these register the street.
_RELAXED = {"abs_pose_min_num_inliers": 15, "abs_pose_min_inlier_ratio": 0.1,
            "filter_min_tri_angle": 0.5, "triangulation_min_angle": 0.5}


@dataclass
class RoundRecord:
    """What one round of the closed loop did."""

    round: int
    pairs_added: int
    pairs: list[tuple[str, str]] = field(repr=False)
    registered_before: int = 0
    registered_after: int = 0
    per_component: list[dict] = field(default_factory=list, repr=False)


@dataclass
class ReconstructResult:
    """The models (largest first, one or more per component of vop's graph) and how they came."""

    output: Path
    reconstructions: list[Any]
    components: list[list[str]]
    matched_pairs: int
    rounds: list[dict]
    report: dict = field(repr=False)

    @property
    def registered(self) -> int:
        """Photos registered, each component counted in its largest model: a photo only in a
        second model is lost for the user (the measure the loop's rounds report)."""
        placed = [{img.name for img in r.images.values() if img.has_pose} for r in self.reconstructions]
        return sum(max((len(p & set(c)) for p in placed), default=0) for c in self.components)


def _pycolmap():
    try:
        import pycolmap  # noqa: PLC0415
    except ImportError as e:  # pragma: no cover - depends on the environment
        from ._native import VopError  # noqa: PLC0415

        raise VopError("vop.reconstruct needs pycolmap: pip install pycolmap") from e
    return pycolmap


def copy_database(src: PathLike, dst: PathLike) -> None:
    """Copies the COLMAP database ``src`` to ``dst`` through SQLite's backup API: what a WAL file
    beside ``src`` still holds is copied too (a file copy would miss it), and ``src`` is opened
    read-only, so the user's database is never modified. ``dst`` is written to a temporary file
    first and renamed into place."""
    from ._native import VopError  # noqa: PLC0415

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
        raise VopError(f"{os.fspath(src)}: cannot read it as a database ({e})") from e
    os.replace(tmp, dst)


def _image_ids(db: Path) -> dict[str, int]:
    con = sqlite3.connect(db)
    try:
        return {name: iid for iid, name in con.execute("SELECT image_id, name FROM images")}
    finally:
        con.close()


def _has_features(db: Path) -> bool:
    if not db.exists():
        return False
    con = sqlite3.connect(db)
    try:
        return con.execute("SELECT COUNT(*) FROM keypoints").fetchone()[0] > 0
    except sqlite3.Error:
        return False
    finally:
        con.close()


def _geometries(db: Path) -> dict[tuple[str, str], int]:
    """{(a, b) sorted: inliers} of every pair the database holds a two-view geometry for (0 when
    it has no usable geometry): what was matched, and what verified."""
    con = sqlite3.connect(db)
    try:
        names = dict(con.execute("SELECT image_id, name FROM images"))
        out = {}
        for pid, rows, config in con.execute("SELECT pair_id, rows, config FROM two_view_geometries"):
            a, b = divmod(pid, _PAIR_ID_BASE)
            if a in names and b in names:
                key = tuple(sorted((names[a], names[b])))
                out[key] = 0 if config in _BAD_CONFIGS else int(rows)
        return out
    finally:
        con.close()


def _write_pairs(path: Path, pairs) -> None:
    """`pairs` (name tuples) as a COLMAP pairs file, through vop's own atomic writer."""
    from . import _native  # noqa: PLC0415

    names = sorted({n for p in pairs for n in p})
    at = {n: i for i, n in enumerate(names)}
    _native.write_pairs(str(path), names, [(at[a], at[b]) for a, b in pairs], "colmap")


def _match(pycolmap, db: Path, pairs_file: Path, seed: int, threads: int) -> None:
    mopts = pycolmap.FeatureMatchingOptions()
    mopts.num_threads = threads
    vopts = pycolmap.TwoViewGeometryOptions()
    vopts.ransac.random_seed = seed
    popts = pycolmap.ImportedPairingOptions()
    popts.match_list_path = str(pairs_file)
    pycolmap.match_image_pairs(str(db), matching_options=mopts, pairing_options=popts,
                               verification_options=vopts, device=pycolmap.Device.cpu)


def _read_candidates(path: Path) -> dict[str, list[tuple[str, int]]]:
    """{image: [(partner, rank)]}, both directions of every ranked candidate, best rank first."""
    from . import load_candidates  # noqa: PLC0415

    c = load_candidates(path)
    out: dict[str, dict[str, int]] = {}
    for q, d, rank in zip(c.query.tolist(), c.db.tolist(), c.rank.tolist()):
        q, d = c.names[q], c.names[d]
        for x, y in ((q, d), (d, q)):
            row = out.setdefault(x, {})
            row[y] = min(row.get(y, rank), rank)
    return {k: sorted(v.items(), key=lambda t: (t[1], t[0])) for k, v in out.items()}


@dataclass
class _Component:
    images: list[str]
    init_pair: Optional[tuple[str, str]]
    thresholds: tuple[int, float, float]  # init_min_num_inliers, init_min_tri_angle, init_max_forward_motion
    models: list[Any] = field(default_factory=list)
    # The mapper's registration and triangulation thresholds relaxed (once, after a stall).
    relaxed: bool = False
    # The last round did not grow this component's model.
    stalled: bool = False
    # Rounds in a row, since the relaxation, that did not grow it.
    no_growth: int = 0

    def registered(self) -> set[str]:
        if not self.models:
            return set()
        return {img.name for img in self.models[0].images.values() if img.has_pose}


def _components(report: dict) -> list[_Component]:
    inits = {i["first_image"]: i for i in report.get("initial_pairs", [])}
    comps = []
    for scene in report.get("scenes", []):
        imgs = list(scene["images"])
        if len(imgs) < 2:
            continue
        init = next((inits[n] for n in imgs if n in inits), None)
        pair, thr = None, (100, 16.0, 0.95)
        if init is not None:
            if init.get("pair"):
                pair = tuple(init["pair"])
                thr = (*_RELAXATION[min(int(init.get("relaxation") or 0), 4)], 0.95)
            hint = init.get("mapper_hint")
            if hint:
                thr = (int(hint["init_min_num_inliers"]), float(hint["init_min_tri_angle"]),
                       float(hint["init_max_forward_motion"]))
        comps.append(_Component(imgs, pair, thr))
    return comps


def _mapper_options(pycolmap, comp: _Component, ids: dict[str, int], seed: int, threads: int,
                    use_pair: bool):
    opts = pycolmap.IncrementalPipelineOptions()
    opts.num_threads = threads
    opts.random_seed = seed
    opts.image_names = list(comp.images)
    m = opts.mapper
    m.init_min_num_inliers, m.init_min_tri_angle, m.init_max_forward_motion = comp.thresholds
    if comp.relaxed:
        m.abs_pose_min_num_inliers = _RELAXED["abs_pose_min_num_inliers"]
        m.abs_pose_min_inlier_ratio = _RELAXED["abs_pose_min_inlier_ratio"]
        m.filter_min_tri_angle = _RELAXED["filter_min_tri_angle"]
        opts.triangulation.min_angle = _RELAXED["triangulation_min_angle"]
    if use_pair and comp.init_pair is not None:
        opts.init_image_id1 = ids[comp.init_pair[0]]
        opts.init_image_id2 = ids[comp.init_pair[1]]
    return opts


def _map(pycolmap, db: Path, images: Path, out: Path, comp: _Component, ids, seed, threads,
         input_dir: Optional[Path] = None) -> list[Any]:
    """The mapper on one component (continuing `input_dir`'s model when given); models largest
    first. From scratch it starts at vop's initial pair, and without it when that start fails."""
    tries = [False] if input_dir is not None else ([True, False] if comp.init_pair else [False])
    best: list[Any] = []
    for use_pair in tries:
        shutil.rmtree(out, ignore_errors=True)
        out.mkdir(parents=True)
        opts = _mapper_options(pycolmap, comp, ids, seed, threads, use_pair)
        recs = pycolmap.incremental_mapping(str(db), str(images), str(out), options=opts,
                                            input_path=str(input_dir) if input_dir else "")
        models = sorted(recs.values(), key=lambda r: -r.num_reg_images())
        if models and (not best or models[0].num_reg_images() > best[0].num_reg_images()):
            best = models
            if models[0].num_reg_images() >= len(comp.images):
                break
    return best


def _ties(img: str, registered: set[str], cands, verified: dict[str, dict[str, int]],
          matched: set[tuple[str, str]], component: set[str]) -> list[tuple[str, str]]:
    """Pairs to match that tie `img` to registered photos, best first: transitive partners
    (registered photos verified with one of its own partners), then its lower-ranked candidates."""
    seen, out = set(), []

    def add(p):
        key = tuple(sorted((img, p)))
        if p != img and p in component and key not in matched and key not in seen:
            seen.add(key)
            out.append(key)

    # Transitive first: a registered photo verified with one of img's own verified partners, by
    # the inliers of the path img - q - p (its weaker hop). That is evidence of overlap; a
    # lower-ranked candidate has only the ranking's.
    score: dict[str, int] = {}
    for q, n1 in verified.get(img, {}).items():
        for p, n2 in verified.get(q, {}).items():
            if p in registered:
                score[p] = max(score.get(p, 0), min(n1, n2))
    for p in sorted(score, key=lambda p: (-score[p], p)):
        add(p)
    for p, _rank in cands.get(img, []):
        if p in registered:
            add(p)
    return out


def _starts(comp: _Component, cands, verified, matched) -> list[tuple[str, str]]:
    """For a component with no model: 2-hop pairs along its strongest verified pairs (a wider
    baseline than either hop), then each photo's next candidates."""
    imgs = set(comp.images)
    hops: dict[tuple[str, str], int] = {}
    for q in comp.images:
        for a, n1 in verified.get(q, {}).items():
            for b, n2 in verified.get(q, {}).items():
                if a < b and a in imgs and b in imgs:
                    key = (a, b)
                    if key not in matched:
                        hops[key] = max(hops.get(key, 0), min(n1, n2))
    out = sorted(hops, key=lambda k: (-hops[k], k))
    for q in comp.images:
        for p, _ in cands.get(q, []):
            key = tuple(sorted((q, p)))
            if p in imgs and key not in matched and key not in hops:
                out.append(key)
                hops[key] = 0
                break
    return out


def reconstruct(
    images: PathLike,
    output: PathLike,
    *,
    seed: int = 0,
    matcher: str = "colmap",
    threads: int = 2,
    database: Optional[PathLike] = None,
    max_features: int = 8192,
    top_k: int = 10,
    max_rounds: int = 6,
    pairs_per_round: int = 2,
    max_pairs_per_image: float = 3.0,
    quiet: bool = True,
    **pairs_options: Any,
) -> ReconstructResult:
    """Images → COLMAP models under ``output`` (``database.db``, ``sparse/0``, ``sparse/1``, … in
    COLMAP's layout, largest model first; ``pairs.txt``, every pair matched; ``reconstruct.json``,
    what each round added).

    ``matcher="colmap"``: COLMAP's SIFT (``max_features``; skipped when ``database`` already holds
    features) matched on vop's pairs. ``matcher="vop"``: vop's own verified matches
    (``vop pairs --database``), the loop's pairs matched by COLMAP on vop's descriptors. Every
    other keyword is a ``vop pairs`` flag (``gps="off"``, ``min_inliers=30``, …).

    ``database``: a COLMAP database to start from (say, your own extraction). It is copied to
    ``output/database.db`` with SQLite's backup API (its WAL included) and never modified; it may
    not be ``output/database.db`` itself. The models are written beside the previous ``sparse/``
    and swapped in, so an interrupted write leaves the previous models.

    The loop spends at most ``pairs_per_round`` new pairs per unregistered photo and round, for at
    most ``max_rounds`` rounds, and never lets the matched pairs exceed ``max_pairs_per_image`` ×
    photos in all (vop's own pairs included)."""
    import vop  # noqa: PLC0415 - the package this module belongs to

    if matcher not in ("colmap", "vop"):
        raise ValueError(f"matcher must be 'colmap' or 'vop', not {matcher!r}")
    pycolmap = _pycolmap()
    images = Path(images)
    out = Path(output)
    out.mkdir(parents=True, exist_ok=True)
    work = out / "vop"
    work.mkdir(exist_ok=True)
    db = out / "database.db"
    if database is not None and Path(database).resolve() == db.resolve():
        from ._native import VopError  # noqa: PLC0415

        # vop writes OUTPUT/database.db itself (matcher="vop" creates it anew): a user's database
        # there would be changed or deleted.
        raise VopError(f"{os.fspath(database)}: pass a database outside the output folder "
                       f"{os.fspath(out)}; vop copies it to {os.fspath(db)} and never modifies yours")
    if database is not None:
        copy_database(database, db)

    # 1. vop's pairs (and, with matcher="vop", its database of verified matches).
    pairs_file, cands_file, report_file = work / "pairs.txt", work / "candidates.txt", work / "report.json"
    opts = dict(pairs_options)
    if matcher == "vop":
        if db.exists():
            db.unlink()
        opts["database"] = str(db)
    res = vop.pairs(images, pairs_file, top_k=top_k, seed=seed, threads=threads, quiet=quiet,
                    report=report_file, save_candidates=str(cands_file), **opts)
    report = res.report
    if matcher == "colmap":
        if not _has_features(db):
            fopts = pycolmap.FeatureExtractionOptions()
            fopts.num_threads = threads
            fopts.sift.max_num_features = max_features
            pycolmap.extract_features(str(db), str(images), camera_mode=pycolmap.CameraMode.AUTO,
                                      extraction_options=fopts, device=pycolmap.Device.cpu)
        _match(pycolmap, db, pairs_file, seed, threads)
    ids = _image_ids(db)
    cands = _read_candidates(cands_file)
    n_images = int(report.get("images") or len(ids))
    budget = int(max_pairs_per_image * n_images)

    # 2. The mapper per component.
    comps = _components(report)
    for k, comp in enumerate(comps):
        comp.models = _map(pycolmap, db, images, work / f"component_{k}" / "round_0", comp, ids, seed, threads)
        # A start that did not grow (two photos of more) has stalled already: relax in round 1.
        comp.stalled = len(comp.registered()) <= 2 < len(comp.images)
        log.info("component %d: %d of %d registered", k, len(comp.registered()), len(comp.images))

    # 3. Close the loop.
    rounds: list[dict] = []
    for r in range(1, max_rounds + 1):
        geo = _geometries(db)
        matched = set(geo)
        verified: dict[str, dict[str, int]] = {}
        for (a, b), n in geo.items():
            if n >= _MIN_TIE_INLIERS:
                verified.setdefault(a, {})[b] = n
                verified.setdefault(b, {})[a] = n
        room = budget - len(matched)
        wanted: dict[int, list[tuple[str, str]]] = {}
        incomplete = []
        for k, comp in enumerate(comps):
            reg = comp.registered()
            missing = [i for i in comp.images if i not in reg]
            if not missing:
                continue
            incomplete.append(k)
            if len(reg) < 2:
                new = _starts(comp, cands, verified, matched)[: pairs_per_round * max(1, len(comp.images) // 2)]
            else:
                new = []
                for img in missing:
                    new += [p for p in _ties(img, reg, cands, verified, matched, set(comp.images))
                            if p not in new][:pairs_per_round]
            if new:
                wanted[k] = new
        if not incomplete:
            break
        # Within the bound: the same share of each component's wish list, round-robin.
        chosen: list[tuple[str, str]] = []
        queues = {k: list(v) for k, v in wanted.items()}
        while room > 0 and any(queues.values()):
            for k in sorted(queues):
                if queues[k] and room > 0:
                    p = queues[k].pop(0)
                    if p not in chosen:
                        chosen.append(p)
                        room -= 1
        chosen_set = set(chosen)
        gets_pairs = {k for k in wanted if chosen_set.intersection(wanted[k])}
        # A component the last round could not grow (or that no pair can help) relaxes the
        # mapper's registration and triangulation once: what stalls a forward-moving or
        # small-baseline scene is not a missing pair but points below 1.5° and poses below 30
        # inliers.
        relax = {k for k in incomplete if not comps[k].relaxed and (k not in gets_pairs or comps[k].stalled)}
        # A relaxed component that still misses photos is mapped again (continued, and from
        # scratch with a seed derived from the round's) until it fails to grow `_PATIENCE` rounds
        # in a row: COLMAP's start and growth order are random, and a stalled model often grows
        # from another start.
        retry = {k for k in incomplete if comps[k].relaxed and comps[k].no_growth < _PATIENCE}
        if not chosen and not relax and not retry:
            break
        before = sum(len(c.registered()) for c in comps)
        if chosen:
            round_pairs = work / f"round_{r}_pairs.txt"
            _write_pairs(round_pairs, chosen)
            _match(pycolmap, db, round_pairs, seed, threads)
        per_comp = []
        for k in sorted(gets_pairs | relax | retry):
            comp = comps[k]
            if k in relax:
                # The start criteria relax with the registration: a scene that stalled may need a
                # start along the optical axis (COLMAP's own relaxation never admits one).
                comp.relaxed = True
                comp.thresholds = _relaxed_start(comp.thresholds)
            prev = len(comp.registered())
            new_dir = work / f"component_{k}" / f"round_{r}"
            candidates = []
            if comp.models and prev >= 2:
                inp = work / f"component_{k}" / f"input_{r}"
                shutil.rmtree(inp, ignore_errors=True)
                inp.mkdir(parents=True)
                comp.models[0].write(str(inp))
                cont = _map(pycolmap, db, images, new_dir, comp, ids, seed, threads, input_dir=inp)
                # The continued model first; the other models of the earlier run stay candidates.
                candidates.append(sorted(cont + comp.models[1:], key=lambda m: -m.num_reg_images()))
            else:
                # No model yet: the new pairs offer wider baselines, and the start criteria relax
                # one step (COLMAP's own relaxation never admits forward motion).
                comp.thresholds = _relaxed_start(comp.thresholds)
            if comp.relaxed or not candidates:
                # From scratch as well: a model that stalled may grow further from another start.
                candidates.append(_map(pycolmap, db, images, work / f"component_{k}" / f"round_{r}_scratch",
                                       comp, ids, _round_seed(seed, r), threads))
            for models in candidates:
                if models and (not comp.models or models[0].num_reg_images() > comp.models[0].num_reg_images()):
                    comp.models = models
            comp.stalled = len(comp.registered()) <= prev
            comp.no_growth = comp.no_growth + 1 if comp.stalled and comp.relaxed else 0
            per_comp.append({"component": k, "size": len(comp.images),
                             "pairs_added": len(chosen_set.intersection(wanted.get(k, []))),
                             "relaxed": k in relax,
                             "registered_before": prev, "registered_after": len(comp.registered())})
        after = sum(len(c.registered()) for c in comps)
        rounds.append({"round": r, "pairs_added": len(chosen), "pairs": [list(p) for p in chosen],
                       "registered_before": before, "registered_after": after, "components": per_comp})
        log.info("round %d: %d pairs, %d relaxed, %d → %d registered", r, len(chosen), len(relax), before, after)

    # 4. The models in COLMAP's layout, largest first; every pair matched.
    models = sorted((m for c in comps for m in c.models if m.num_reg_images() > 0),
                    key=lambda m: -m.num_reg_images())
    # Written beside the old models and swapped in: an interruption leaves the old ones or the new.
    sparse = out / "sparse"
    fresh = Path(tempfile.mkdtemp(prefix=".sparse-", dir=out))
    for i, m in enumerate(models):
        d = fresh / str(i)
        d.mkdir(parents=True)
        m.write(str(d))
    old = None
    if sparse.exists():
        old = Path(tempfile.mkdtemp(prefix=".sparse-old-", dir=out))
        os.replace(sparse, old / "sparse")
    os.replace(fresh, sparse)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    geo = _geometries(db)
    _write_pairs(out / "pairs.txt", sorted(geo))
    summary = {
        "format": "vop-reconstruct", "version": 1, "seed": seed, "matcher": matcher,
        "images": n_images, "matched_pairs": len(geo), "vop_pairs": len(res.pairs), "budget": budget,
        "components": [{"size": len(c.images), "registered": len(c.registered()),
                        "models": [m.num_reg_images() for m in c.models],
                        "init_pair": list(c.init_pair) if c.init_pair else None, "relaxed": c.relaxed,
                        "thresholds": list(c.thresholds)} for c in comps],
        "rounds": rounds,
    }
    with tempfile.NamedTemporaryFile("w", dir=out, delete=False, suffix=".tmp") as f:
        json.dump(summary, f, indent=1)
    os.replace(f.name, out / "reconstruct.json")
    return ReconstructResult(output=out, reconstructions=models, components=[c.images for c in comps],
                             matched_pairs=len(geo), rounds=rounds, report=report)
