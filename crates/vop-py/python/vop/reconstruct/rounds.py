"""Which pairs a round of the loop matches: for each photo the mapper left out, the pairs that tie
it to what is registered; for a scene with no model, wider baselines for a start; and a fair
share of the pair budget for every scene."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from .. import api
from .scenes import Component

Pair = tuple[str, str]


def read_candidates(path: Path) -> dict[str, list[tuple[str, int]]]:
    """``{photo: [(partner, rank)]}``, both directions of every ranked candidate, best rank first."""
    c = api.load_candidates(path)
    out: dict[str, dict[str, int]] = {}
    for q, d, rank in zip(c.query.tolist(), c.db.tolist(), c.rank.tolist()):
        q, d = c.names[q], c.names[d]
        for x, y in ((q, d), (d, q)):
            row = out.setdefault(x, {})
            row[y] = min(row.get(y, rank), rank)
    return {k: sorted(v.items(), key=lambda t: (t[1], t[0])) for k, v in out.items()}


def ties(img: str, registered: set[str], cands, verified: dict[str, dict[str, int]],
         matched: set[Pair], component: set[str]) -> list[Pair]:
    """Pairs to match that tie ``img`` to registered photos, best first: transitive partners
    (registered photos verified with one of its own verified partners, by the weaker hop's
    inliers: evidence of overlap, one hop further along the scene), then its lower-ranked
    candidates (the ranking's evidence only)."""
    seen: set[Pair] = set()
    out: list[Pair] = []

    def add(p: str) -> None:
        key = (img, p) if img < p else (p, img)
        if p != img and p in component and key not in matched and key not in seen:
            seen.add(key)
            out.append(key)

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


def starts(comp: Component, cands, verified: dict[str, dict[str, int]], matched: set[Pair]) -> list[Pair]:
    """For a scene with no model: 2-hop pairs along its strongest verified pairs (a wider baseline
    than either hop), then each photo's next candidate."""
    imgs = set(comp.images)
    hops: dict[Pair, int] = {}
    for q in comp.images:
        for a, n1 in verified.get(q, {}).items():
            for b, n2 in verified.get(q, {}).items():
                if a < b and a in imgs and b in imgs and (a, b) not in matched:
                    hops[(a, b)] = max(hops.get((a, b), 0), min(n1, n2))
    out = sorted(hops, key=lambda k: (-hops[k], k))
    for q in comp.images:
        for p, _ in cands.get(q, []):
            key = (q, p) if q < p else (p, q)
            if p in imgs and key not in matched and key not in hops:
                out.append(key)
                hops[key] = 0
                break
    return out


def wishes(comp: Component, cands, verified, matched: set[Pair], per_photo: int,
           only: Optional[set[str]] = None) -> list[Pair]:
    """The pairs ``comp`` would match this round: ``per_photo`` ties per missing photo (of
    ``only``, when given), or starts (as many per two photos) while it has no start that grew."""
    reg = comp.registered()
    if not comp.started():
        got = starts(comp, cands, verified, matched)
        if only is not None:
            got = [p for p in got if only.issuperset(p)]
        return got[: per_photo * max(1, len(comp.images) // 2)]
    out: list[Pair] = []
    inside = set(comp.images)
    for img in comp.images:
        if img not in reg and (only is None or img in only):
            out += [p for p in ties(img, reg, cands, verified, matched, inside) if p not in out][:per_photo]
    return out


def share(wanted: dict[int, list[Pair]], room: int) -> list[Pair]:
    """At most ``room`` pairs, the same share of each scene's wish list: round-robin, scene order."""
    chosen: list[Pair] = []
    taken: set[Pair] = set()
    queues = {k: list(v) for k, v in wanted.items()}
    while room > 0 and any(queues.values()):
        for k in sorted(queues):
            while queues[k] and room > 0:
                p = queues[k].pop(0)
                if p not in taken:
                    taken.add(p)
                    chosen.append(p)
                    room -= 1
                    break
    return chosen
