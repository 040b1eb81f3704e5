#!/usr/bin/env python3
"""Golden test: vop's reference modes against the authors' formulas, computed here with numpy and
faiss-cpu's range search (as the authors do), on fixed seeded embeddings imported into vop.

    VOP_BIN=target/debug/vop .venv/bin/python -m tests.e2e.golden_reference

Checks, on 30 images with raw (un-normalised) patches and [CLS] tokens:
- the prefilter: top-20 by raw [CLS] dot product, own image excluded (`--method global --mode reference`);
- `Voting.rerank` (`--mode reference --prefilter 20`): the shortlist is the database, N = 20,
  t_p = max(0, n_pd/256 · ln(N/(n_p + 1e-5))), votes mapped to image ids (the reference bins them
  by shortlist slot: the intended mapping is reproduced, see docs/formats.md);
- `Voting.query_each` (`--mode reference-each`, prefilter 0 and 20): every image is the database,
  own patches dropped from the votes, one n_i per query, t = max(0, n_pd/256 · ln((N−1)/(n_i + 1e-5)));
- the reference radius estimate (`--epsilon-estimate reference-channel-median`).
Top-10 lists must be equal and scores within 1e-3 relative. The embeddings are built so that no
cosine lies within 1e-2 of the threshold (so f16 storage cannot move a neighbour across it).

Then `edge_cases` on 120 images (D = 128) reaches what the ring of 30 cannot: cosines within 1e-3
of τ on both sides (decided on the f16-stored patches), clipped weights in both functions, the
TF-IDF fallback both ways under vop's rule and the authors' rule, the radius sample of > 100
images (torch's permutation), and `--mode reference-each` alone giving the authors' defaults.
"""
import os
import subprocess
import sys
import tempfile

import numpy as np
from tests.e2e import check

try:
    import faiss
except ImportError:
    # scripts/test installs the pinned faiss-cpu: in CI its absence is a broken install, not a
    # reason to compare against numpy alone. A developer without it gets the numpy range search,
    # and the last line says which one was used.
    if os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no"):
        raise SystemExit("golden: faiss-cpu (pinned in scripts/requirements.txt) does not import; CI needs it")
    faiss = None

VOP = os.environ.get("VOP_BIN", os.path.join(os.path.dirname(__file__), "..", "..", "target", "debug", "vop"))
N, P, D, G = 30, 256, 64, 48
CENTRES, WINDOW = 40, 12
RADIUS = 0.3
TAU = 1.0 - RADIUS
EPS = 1e-5


def embeddings(seed=7):
    """Images on a ring of 40 orthonormal patch centres: image i draws its patches from a window
    of 12 centres starting at i·40/30, so overlap falls off with ring distance (graded scores);
    every patch is scaled by a random factor (raw, not unit); [CLS] tokens follow the window."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((D, D)))
    centres = q[:, :CENTRES].T  # 40 orthonormal rows
    patches = np.zeros((N, P, D), np.float32)
    glob = np.zeros((N, G), np.float32)
    gbase = rng.standard_normal((CENTRES, G))
    for i in range(N):
        start = (i * CENTRES) // N
        picks = (start + rng.integers(0, WINDOW, P)) % CENTRES
        noise = rng.standard_normal((P, D)) * 0.01
        scale = rng.uniform(0.5, 3.0, (P, 1))
        patches[i] = ((centres[picks] + noise) * scale).astype(np.float32)
        w = (start + np.arange(WINDOW)) % CENTRES
        glob[i] = (gbase[w].mean(0) + 0.3 * rng.standard_normal(G)) * rng.uniform(0.5, 2.0)
    names = np.array([f"img{i:02d}.png" for i in range(N)])
    return names, patches, glob


EDGE_D, RARE, SIDES = 128, 80, 8


def edge_embeddings(n, hubs, seed=11, near=2):
    """Data that reaches what the ring above cannot (issue 38), D = 128: `n` images on a ring of
    40 orthonormal centres (window 12, noise 1e-3), where
    - every image holds one "rare" direction (80 of them, so each in 1–2 images) and `near`
      patches at cosine τ ± (2…8)·1e-4 from a rare direction of another image (a side direction
      makes up the rest of their unit length): f16 storage and > versus ≥ decide which of these
      are neighbours, each nudged to stay ≥ 1e-5 from τ, where f32 and f64 could disagree;
    - the `hubs` hold every centre: a neighbour in every other image, n_i = N − 1, so query_each
      clips all their weights to 0 (all-zero weighted scores);
    - with n > 100 the radius sample is torch's permutation, and the [CLS] shortlist of 20 on a
      ring of 120 puts a query's central centres in every shortlisted image (rerank's n_p = N:
      clipped patch weights)."""
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.standard_normal((EDGE_D, EDGE_D)))
    centres, rare, sides = q[:, :CENTRES].T, q[:, CENTRES:CENTRES + RARE].T, q[:, CENTRES + RARE:].T
    patches = np.zeros((n, P, EDGE_D), np.float32)
    glob = np.zeros((n, G), np.float32)
    gbase = rng.standard_normal((CENTRES, G))
    deltas = np.array([-8, -6, -4, -2, 2, 4, 6, 8]) * 1e-4
    for i in range(n):
        start = (i * CENTRES) // n
        picks = np.arange(P) % CENTRES if i in hubs else (start + rng.integers(0, WINDOW, P)) % CENTRES
        # Noise keeps every other patch ≥ 1e-5 below a patch's cosine with itself: the authors'
        # query_each drops the best neighbour of each patch as "itself" (`a[1:]`).
        rows = centres[picks] + rng.standard_normal((P, EDGE_D)) * 1e-3
        rows[0] = rare[i % RARE] + rng.standard_normal(EDGE_D) * 5e-4
        for k in range(near):
            c = TAU + deltas[(i + k) % len(deltas)]
            rows[1 + k] = rare[(i + 7 * k + 3) % RARE] * c + sides[(i + k) % SIDES] * np.sqrt(1 - c * c)
        patches[i] = (rows * rng.uniform(0.5, 3.0, (P, 1))).astype(np.float32)
        w = (start + np.arange(WINDOW)) % CENTRES
        glob[i] = (gbase[w].mean(0) + 0.02 * rng.standard_normal(G)) * rng.uniform(0.5, 2.0)
    flat = stored(patches).reshape(-1, EDGE_D)
    for i in range(n):
        for k in range(1, near + 1):
            for _ in range(100):
                v = stored(patches[i, k][None, None])[0, 0]
                if np.abs(flat @ v - TAU).min() > 1e-5:
                    break
                patches[i, k] *= np.float32(rng.uniform(0.9, 1.1))
            flat[i * P + k] = stored(patches[i, k][None, None])[0, 0]
    names = np.array([f"e{i:03d}.png" for i in range(n)])
    return names, patches, glob


def unit(x):
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def range_search(query, db, thr):
    """Neighbours (index, inner product) of every query row in `db` with IP > thr, best first."""
    if faiss is not None:
        index = faiss.IndexFlatIP(db.shape[1])
        index.add(db.astype(np.float32))
        lims, dist, ids = index.range_search(query.astype(np.float32), thr)
        out = []
        for k in range(len(query)):
            d, i = dist[lims[k]:lims[k + 1]], ids[lims[k]:lims[k + 1]]
            o = np.argsort(-d, kind="stable")
            out.append((i[o], d[o]))
        return out
    sims = query @ db.T
    out = []
    for row in sims:
        i = np.nonzero(row > thr)[0]
        o = np.argsort(-row[i], kind="stable")
        out.append((i[o], row[i][o]))
    return out


def prefilter(glob, k):
    s = glob.astype(np.float64) @ glob.astype(np.float64).T
    np.fill_diagonal(s, -np.inf)
    return [list(np.argsort(-s[i], kind="stable")[:k]) for i in range(len(glob))], s


def stored(patches):
    """The patches as vop's index holds them (f16) and normalises them when read."""
    return unit(patches.astype(np.float16).astype(np.float64))


def rerank(patches, short, tau=TAU, clipped=None):
    """Voting.rerank with the votes mapped to image ids; returns weighted scores per query.
    `clipped` (a list) collects how many patch weights max(0, ·) clipped."""
    pn = stored(patches)
    n_img = len(patches)
    out = []
    for i in range(n_img):
        ids = short[i]
        db = pn[ids].reshape(-1, patches.shape[2])
        nb = range_search(pn[i], db, tau)
        n_db = len(ids)
        votes = np.zeros(n_img)
        for a, d in nb:
            if len(a) == 0:
                continue
            img = a // P
            nid, ni = len(a), len(np.unique(img))
            t = nid / P * np.log(n_db / (ni + EPS))
            if clipped is not None:
                clipped.append(t < 0)
            t = max(0.0, t)
            np.add.at(votes, np.asarray(ids)[img], d * t)
        out.append(votes)
    return out


def query_each(patches, tau=TAU, weighted=True, clipped=None):
    """Voting.query_each: (weighted or plain) scores per query; `clipped` collects, per query,
    whether max(0, ·) clipped its weights (n_i = N − 1 makes them all 0)."""
    pn = stored(patches)
    n_img, dim = patches.shape[0], patches.shape[2]
    db = pn.reshape(-1, dim)
    out = []
    for i in range(n_img):
        nb = range_search(pn[i], db, tau)
        # The query's own patch is its first neighbour (cosine 1); own patches are dropped below.
        nid = np.array([len(a) - 1 for a, _ in nb])
        imgs = [a[1:] // P for a, _ in nb]
        sims = [d[1:] for _, d in nb]
        found = np.hstack(imgs)
        mask = found != i
        ni = len(np.unique(found[mask]))
        raw_t = nid / P * np.log((n_img - 1) / (ni + EPS))
        if clipped is not None:
            clipped.append(bool((raw_t < 0).any()))
        t = np.maximum(raw_t, 0) if weighted else np.ones(P)
        w = np.hstack([s * t[p] for p, s in enumerate(sims)])[mask]
        votes = np.zeros(n_img)
        np.add.at(votes, found[mask], w)
        out.append(votes)
    return out


def torch_randperm(n, seed=42):
    """torch.randperm(n) after torch.manual_seed(seed): a Fisher–Yates shuffle on the raw 32-bit
    outputs of MT19937 seeded by init_genrand(seed), which numpy's legacy RandomState also uses
    (checked against torch 2.16: docs/formats.md)."""
    raw = np.random.RandomState(seed)._bit_generator.random_raw(max(n - 1, 0))
    r = list(range(n))
    for i in range(n - 1):
        z = int(raw[i]) % (n - i)
        r[i], r[z + i] = r[z + i], r[i]
    return r


def channel_radius(patches):
    """register.py's radius: 100 images drawn by torch.randperm(N) after manual_seed(42)."""
    x = patches.astype(np.float16).astype(np.float64)[torch_randperm(len(patches))[:100]]
    s = x.sum(1, keepdims=True)  # Σ_i x_id
    nrm = np.linalg.norm(x, axis=1, keepdims=True)
    val = np.sign(x) * s / (nrm * np.sqrt(P))
    v = np.sort(val.astype(np.float32).ravel())
    med = v[(len(v) - 1) // 2]  # torch.median: lower middle
    return np.round(med * 10) / 10  # ties to even, as torch.round


def top10(scores, allowed):
    cand = [(j, scores[j]) for j in allowed]
    cand.sort(key=lambda x: (-x[1], x[0]))
    return cand[:10]


def vop(*args):
    r = subprocess.run([VOP, *map(str, args), "-q"], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"vop {' '.join(map(str, args))} failed: {r.stderr}")


def read_candidates(path):
    import json
    lists, settings = {}, {}
    for line in open(path):
        if line.startswith("# settings "):
            settings = json.loads(line[len("# settings "):])
        if line.startswith("#") or not line.strip():
            continue
        q, d, s, _ = line.split()
        lists.setdefault(q, []).append((d, float(s)))
    return lists, settings


def compare(label, got, want, names, full=None):
    """Top-10 lists equal and scores within 1e-3 relative. With `full` (every query's scores for
    every image) two images may trade places when their wanted scores are within 1e-5 relative:
    f32 sums in vop and f64 sums here order exact-looking ties differently."""
    bad = 0
    index = {n: j for j, n in enumerate(names)}
    for i in range(len(names)):
        g = got.get(names[i], [])
        w = [(names[j], s) for j, s in want[i]]
        tied = full is not None and len(g) == len(w) and all(
            abs(full[i][index[gn]] - ws) <= 1e-5 * max(abs(ws), 1e-9) for (gn, _), (_, ws) in zip(g, w))
        if [x[0] for x in g] != [x[0] for x in w] and not tied:
            bad += 1
            print(f"{label}: {names[i]} ranks {[x[0] for x in g]} want {[x[0] for x in w]}")
            continue
        for (gn, gs), (_, ws) in zip(g, w):
            if abs(gs - ws) > 1e-3 * max(abs(ws), 1e-9):
                bad += 1
                print(f"{label}: {names[i]} → {gn}: score {gs} want {ws}")
    check(bad == 0, f"{label}: {bad} differences")
    print(f"golden: {label}: top-10 lists and scores of {len(names)} queries equal (rel. 1e-3)")


def main():
    names, patches, glob = embeddings()
    pn = unit(patches.astype(np.float64)).reshape(-1, D)
    # The construction keeps every cosine away from the threshold.
    sims = pn @ pn.T
    gap = np.abs(sims - TAU).min()
    check(gap > 1e-2, f"a cosine lies within {gap} of the threshold")
    with tempfile.TemporaryDirectory() as d:
        idx = import_index(d, "ring", names, patches, glob)
        img_dir = os.path.join(d, "images_ring")
        c = lambda n: os.path.join(d, n)  # noqa: E731

        short, cls = prefilter(glob, 20)
        vop("retrieve", idx, "--out", c("g.txt"), "--method", "global", "--mode", "reference",
            "--prefilter", 20, "-k", 10)
        got, _ = read_candidates(c("g.txt"))
        compare("prefilter (raw [CLS] dot, top 20)", got,
                [[(j, cls[i, j]) for j in short[i][:10]] for i in range(N)], names)

        # vop's per-query fallback rule here: the weighted formulas rank (the authors' rule, the
        # reference modes' default, ranks one scene unweighted: checked below).
        common = ["--radius", RADIUS, "--tfidf", "on", "--tfidf-fallback", "queries", "-k", 10]
        vop("retrieve", idx, "--out", c("r.txt"), "--mode", "reference", "--prefilter", 20, *common)
        got, st = read_candidates(c("r.txt"))
        check(st["scores_used"] == "weighted", st)
        want = rerank(patches, short)
        compare("Voting.rerank (prefilter 20)", got, [top10(want[i], short[i]) for i in range(N)], names)

        each = query_each(patches)
        # The two reference functions differ here (N, n_i, own patches), so the test tells them apart.
        differ = sum(abs(each[i][j] - want[i][j]) > 1e-2 * abs(want[i][j]) for i in range(N) for j in short[i])
        check(differ > N, f"rerank and query_each agree on this data ({differ}): the test would not discriminate")
        vop("retrieve", idx, "--out", c("e.txt"), "--mode", "reference-each", "--prefilter", 0, *common)
        got, st = read_candidates(c("e.txt"))
        check(st["scores_used"] == "weighted", st)
        compare("Voting.query_each (no prefilter)", got,
                [top10(each[i], [j for j in range(N) if j != i]) for i in range(N)], names)
        vop("retrieve", idx, "--out", c("e20.txt"), "--mode", "reference-each", "--prefilter", 20, *common)
        got, _ = read_candidates(c("e20.txt"))
        compare("Voting.query_each masked by the [CLS] top 20", got,
                [top10(each[i], short[i]) for i in range(N)], names)

        # Bad files: one line naming the file and the problem, exit 1, nothing written.
        bad = {
            "duplicate": (np.array([*names[:-1], names[0]]), patches, glob, "appears twice"),
            "unknown": (np.array([*names[:-1], "nothere.png"]), patches, glob, "nothere.png"),
            "shape": (names, patches[:, :128], glob, "256"),
            "nan": (names, np.where(np.arange(P)[None, :, None] == 3, np.nan, patches).astype(np.float32), glob,
                    "not finite"),
            "globals": (names, patches, glob[:-1], "global has shape"),
        }
        for label, (n_, p_, g_, needle) in bad.items():
            f = c(f"bad_{label}.npz")
            np.savez(f, names=n_, patches=p_, **{"global": g_})
            out = c(f"bad_{label}.vopi")
            r = subprocess.run([VOP, "index", img_dir, "--embeddings", f, "--out", out], capture_output=True, text=True)
            err = r.stderr.strip()
            check(r.returncode == 1 and needle in err and f in err and len(err.splitlines()) == 1, (label, r.returncode, err))
            check(not os.path.exists(out), label)
        print(f"golden: {len(bad)} bad embedding files refused with one line naming the file")

        r = channel_radius(patches)
        vop("retrieve", idx, "--out", c("x.txt"), "--mode", "reference-each",
            "--epsilon-estimate", "reference-channel-median", "-k", 10)
        _, st = read_candidates(c("x.txt"))
        check(abs(st["epsilon"] - (1 - r)) < 1e-6, (st["epsilon"], r))
        print(f"golden: reference radius estimate r = {r} (τ = {st['epsilon']:.3f}) equals the formula")
        edge_cases(d, c)
    print(f"golden: ok ({'faiss ' + faiss.__version__ if faiss else 'numpy'} range search)")


def import_index(d, tag, names, patches, glob):
    from PIL import Image
    img_dir = os.path.join(d, f"images_{tag}")
    os.makedirs(img_dir)
    for n in names:
        Image.new("RGB", (32, 24), (90, 120, 200)).save(os.path.join(img_dir, n))
    npz = os.path.join(d, f"{tag}.npz")
    np.savez(npz, names=names, patches=patches, **{"global": glob})
    idx = os.path.join(d, f"{tag}.vopi")
    vop("index", img_dir, "--embeddings", npz, "--out", idx)
    return idx


def edge_cases(d, c):
    """What the ring of 30 cannot reach (issue 38): > 100 images, cosines within 1e-3 of τ,
    clipped weights, the fallback both ways, and the reference modes' defaults."""
    hubs = {5, 35, 65, 95}
    names, patches, glob = edge_embeddings(120, hubs)
    n = len(names)
    # Every near-threshold cosine, as vop stores and normalises the patches, is ≥ 1e-5 from τ
    # (f32 against f64 cannot flip it) and hundreds are within 1e-3 of it, on both sides.
    flat = stored(patches).reshape(-1, EDGE_D)
    near = np.array([i * P + k for i in range(n) for k in (1, 2)])
    gaps = flat[near] @ flat.T - TAU
    check(np.abs(gaps).min() > 1e-5, np.abs(gaps).min())
    above, below = int(((gaps > 0) & (gaps < 1e-3)).sum()), int(((gaps < 0) & (gaps > -1e-3)).sum())
    check(above > 100 and below > 100, (above, below))
    idx = import_index(d, "edge", names, patches, glob)
    short, cls = prefilter(glob, 20)

    # The mode alone is the authors' retrieval: [CLS] top-20 mask, register.py's radius over
    # torch.randperm(120)[:100], unweighted (their rule for one scene).
    r = channel_radius(patches)
    vop("retrieve", idx, "--out", c("edge_default.txt"), "--mode", "reference-each", "-k", 10)
    got, st = read_candidates(c("edge_default.txt"))
    check((st["prefilter"], st["tfidf_fallback"], st["scores_used"]) == (20, "reference", "unweighted"), st)
    check(abs(st["epsilon"] - (1 - r)) < 1e-6, (st["epsilon"], r))
    plain = query_each(patches, tau=1 - r, weighted=False)
    compare(f"edge: reference-each alone (r = {r} from torch's sample, [CLS] top 20, unweighted)", got,
            [top10(plain[i], short[i]) for i in range(n)], names, plain)

    # Near τ, clipped weights: vop's per-query rule keeps the weights (4 of 120 queries all-zero).
    clipped = []
    each = query_each(patches, clipped=clipped)
    check(sum(clipped) == len(hubs) and all((each[h] == 0).all() for h in hubs), sum(clipped))
    edge = ["--radius", RADIUS, "--tfidf", "on", "--tfidf-fallback", "queries", "-k", 10]
    vop("retrieve", idx, "--out", c("edge_each.txt"), "--mode", "reference-each", "--prefilter", 0, *edge)
    got, st = read_candidates(c("edge_each.txt"))
    check((st["scores_used"], st["all_zero_weighted_queries"]) == ("weighted", len(hubs)), st)
    compare("edge: query_each near τ with clipped weights (f16-stored patches)", got,
            [top10(each[i], [j for j in range(n) if j != i]) for i in range(n)], names, each)
    clipped = []
    want = rerank(patches, short, clipped=clipped)
    check(sum(clipped) > 100, sum(clipped))
    vop("retrieve", idx, "--out", c("edge_rerank.txt"), "--mode", "reference", "--prefilter", 20, *edge)
    got, _ = read_candidates(c("edge_rerank.txt"))
    compare(f"edge: rerank near τ, {sum(clipped)} patch weights clipped", got,
            [top10(want[i], short[i]) for i in range(n)], names, want)
    # The authors' rule on the same run ranks unweighted.
    vop("retrieve", idx, "--out", c("edge_ref.txt"), "--mode", "reference-each", "--prefilter", 0,
        *edge[:-4], "--tfidf-fallback", "reference", "-k", 10)
    got, st = read_candidates(c("edge_ref.txt"))
    check(st["scores_used"] == "unweighted", st)
    plain = query_each(patches, weighted=False)
    compare("edge: the authors' TF-IDF rule (one scene: unweighted)", got,
            [top10(plain[i], [j for j in range(n) if j != i]) for i in range(n)], names, plain)

    # The fallback the other way: 7 hubs of 12 images, so at least half of the queries are
    # all-zero and vop's rule falls back too.
    names, patches, glob = edge_embeddings(12, set(range(7)), seed=5)
    zero = sum(bool((e == 0).all()) for e in query_each(patches))
    check(2 * zero >= 12, zero)
    idx = import_index(d, "hubs", names, patches, glob)
    vop("retrieve", idx, "--out", c("hubs.txt"), "--mode", "reference-each", "--prefilter", 0, *edge)
    got, st = read_candidates(c("hubs.txt"))
    check((st["scores_used"], st["all_zero_weighted_queries"]) == ("unweighted", zero), st)
    plain = query_each(patches, weighted=False)
    compare("edge: vop's rule falls back when half the queries are all-zero", got,
            [top10(plain[i], [j for j in range(12) if j != i]) for i in range(12)], names, plain)


if __name__ == "__main__":
    main()
