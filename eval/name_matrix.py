#!/usr/bin/env python3
"""Same photos, same model: what should not matter, varied (issue 52).

    .venv/bin/python -m eval.name_matrix [--sets a,b|all] [--mixed] [--perms 5] [--seeds 5]
                                         [--methods exhaustive,pairs] [--threads 2] [--edges-only]

Every set (and, with --mixed, the folder of all sets) is copied under `--perms` name permutations:
permutation 0 keeps the original names, odd ones are seeded shuffles of flat names
(`img_XXXX.jpg`), even ones (≥ 2) spread the shuffled photos over three sub-folders
(`dK/img_XXXX.jpg`). Each permutation gets its own COLMAP SIFT extraction (COLMAP numbers images
by name), then, per method, one matching (two-view RANSAC seed 0) and the mapper on `--seeds`
seeds, threaded with default options: as users run `colmap mapper`.

- exhaustive: every pair (`match_exhaustive`).
- pairs: `vop pairs IMAGES --seed 0` with its defaults, then `match_image_pairs` of that file.
- pairs+start: the same matches; each scene the report's `mapper_starts` lists is mapped alone
  with the settings vop prints for it (the scene's photos, the start criteria, and for a forward
  scene the looser registration, with the EXIF intrinsics kept where every photo has them), as a
  user who follows vop's printed hint does; the other photos
  with COLMAP's defaults. On a set with no such scene it is `pairs` and not run.
- exhaustive+start: every pair's matches, mapped as `pairs+start` maps (vop's printed start and,
  for a forward scene, the looser registration): exhaustive matching with the same relaxed mapper.
- reconstruct: `vop.reconstruct(IMAGES, OUT, seed=S, threads=T, database=base.db)`: the tool, whole
  per seed (vop's pairs, the permutation's extraction copied, matching, mapping, the loop).

Besides registrations, the script measures how much vop's selection moves under renaming, with no
COLMAP involved: the pairs of every permutation, mapped back to the original names, against
permutation 0's (`edges_same`: identical sets; `jaccard`). `--edges-only` stops there.

With --mixed, each set's pairs inside the mixed folder (permutation 0) are compared with the
set's pairs alone (`company`: the same pairs, Jaccard), and the mixed folder's pairs per photo
recorded: a scene's graph must not depend on the company it keeps.

Registered = the sum over scenes of the most photos of that scene in one model (a photo in a second
model counts as lost), as in eval/no_scene_lost.py. Results: docs/evaluation/name_matrix.json (every
run; runs already there are kept unless --redo) and name_matrix.md (the table).
"""
import argparse
import json
import os
import random
import shutil
import subprocess
import time

from eval import common as ce
from eval import no_scene_lost as nsl
from eval.common import ROOT

WORK = os.path.join(ROOT, "eval", "work", "name_matrix")
OUT = os.path.join(ROOT, "docs", "evaluation")


def permuted_copy(src_dirs, dst, perm):
    """Copies the images of `src_dirs` ([(set, folder)]) to `dst` under permutation `perm`;
    returns {new name: (set, original name)}."""
    shutil.rmtree(dst, ignore_errors=True)
    os.makedirs(dst)
    files = [(s, d, f) for s, d in src_dirs for f in sorted(os.listdir(d))
             if f.lower().endswith((".jpg", ".jpeg", ".png"))]
    mapping = {}
    if perm == 0:
        names = [f if len(src_dirs) == 1 else f"{s}/{f}" for s, _, f in files]
    else:
        rng = random.Random(1000 + perm)
        order = list(range(len(files)))
        rng.shuffle(order)
        names = [None] * len(files)
        for new_i, k in enumerate(order):
            ext = os.path.splitext(files[k][2])[1].lower()
            base = f"img_{new_i:04d}{ext}"
            names[k] = base if perm % 2 else f"d{rng.randrange(3)}/{base}"
    for (s, d, f), name in zip(files, names):
        os.makedirs(os.path.dirname(os.path.join(dst, name)), exist_ok=True)
        shutil.copy(os.path.join(d, f), os.path.join(dst, name))
        mapping[name] = (s, f)
    return mapping


def prepare(label, src_dirs, perm):
    """(work, images, base.db, mapping) of one permutation; extracted once."""
    work = os.path.join(WORK, label, f"p{perm}")
    images = os.path.join(work, "images")
    base = os.path.join(work, "base.db")
    mapping_file = os.path.join(work, "mapping.json")
    if not (os.path.exists(base) and os.path.exists(mapping_file)):
        os.makedirs(work, exist_ok=True)
        mapping = permuted_copy(src_dirs, images, perm)
        ce.write_json(mapping_file, mapping)
        t = time.time()
        ce.extract(base + ".tmp", images, max_features=8192)
        os.replace(base + ".tmp", base)
        print(f"{label} p{perm}: extracted in {time.time() - t:.0f} s", flush=True)
    return work, images, base, json.load(open(mapping_file))


def vop_pairs(work, images, threads):
    """The plain pairs file of this build (keyed by its hash, made once), as original names."""
    pf = os.path.join(work, f"pairs.{nsl.binary_tag(nsl.VOP)}.txt")
    if not os.path.exists(pf):
        r = subprocess.run([nsl.VOP, "-q", "--seed", "0", "--threads", str(threads), "pairs", images,
                            "--out", pf + ".tmp", "--report", pf[:-4] + ".json"], capture_output=True, text=True)
        if r.returncode != 0:
            raise RuntimeError(r.stderr)
        os.replace(pf + ".tmp", pf)
    return pf


def original_pairs(pf, mapping):
    out = set()
    for line in open(pf):
        f = line.split()
        if len(f) == 2:
            a, b = (tuple(mapping[x]) for x in f)
            out.add(tuple(sorted((a, b))))
    return out


def starts_of(pf):
    """The report's `mapper_starts` of the pairs file `pf`."""
    return json.load(open(pf[:-4] + ".json")).get("mapper_starts", [])


def map_with_starts(db, images, out, starts, seed, threads):
    """Each scene of `starts` alone with vop's printed settings, the rest with the defaults;
    returns every reconstruction."""
    import pycolmap
    ids = {img.name: img.image_id for img in pycolmap.Database.open(db).read_all_images()}
    recs, started = {}, set()
    for k, st in enumerate(starts):
        opts = pycolmap.IncrementalPipelineOptions()
        opts.image_names = st["scene_images"]
        opts.mapper.init_min_num_inliers = st["init_min_num_inliers"]
        opts.mapper.init_min_tri_angle = st["init_min_tri_angle"]
        opts.mapper.init_max_forward_motion = st["init_max_forward_motion"]
        reg = st.get("registration")
        if reg:
            opts.mapper.abs_pose_min_num_inliers = reg["abs_pose_min_num_inliers"]
            opts.mapper.abs_pose_min_inlier_ratio = reg["abs_pose_min_inlier_ratio"]
            opts.mapper.filter_min_tri_angle = reg["filter_min_tri_angle"]
            opts.triangulation.min_angle = reg["tri_min_angle"]
        if st.get("keep_intrinsics"):
            opts.ba_refine_focal_length = False
            opts.ba_refine_extra_params = False
        _, r = ce.mapping(db, images, f"{out}_start{k}", seed=seed, threads=threads, options=opts)
        recs.update({(k, i): m for i, m in r.items()})
        started |= set(st["scene_images"])
    rest = sorted(set(ids) - started)
    if len(rest) >= 2:
        opts = pycolmap.IncrementalPipelineOptions()
        opts.image_names = rest
        _, r = ce.mapping(db, images, f"{out}_rest", seed=seed, threads=threads, options=opts)
        recs.update({("rest", i): m for i, m in r.items()})
    return recs


def run_cell(method, work, images, base, scene_of, pf, seed, threads):
    d, db = nsl.fresh_cell(work, method, seed)
    t = time.time()
    if method == "reconstruct":
        import vop  # noqa: PLC0415
        res = vop.reconstruct(images, os.path.join(d, "out"), seed=seed, threads=threads, database=base)
        row = nsl.summarize(dict(enumerate(res.reconstructions)), scene_of, time.time() - t,
                            res.matched_pairs, len(scene_of))
        shutil.rmtree(d, ignore_errors=True)
        return row
    if method in ("exhaustive", "exhaustive+start"):
        src = nsl.matched_db(work, "exhaustive", None, threads)
    else:
        src = nsl.matched_db(work, os.path.basename(pf)[:-4], pf, threads)
    shutil.copy(src, db)
    pairs = ce.matched_pair_count(db)
    if method in ("pairs+start", "exhaustive+start"):
        recs = map_with_starts(db, images, os.path.join(d, "sparse"), starts_of(pf), seed, threads)
    else:
        _, recs = ce.mapping(db, images, os.path.join(d, "sparse"), seed=seed, threads=threads)
    row = nsl.summarize(recs, scene_of, time.time() - t, pairs, len(scene_of))
    shutil.rmtree(d, ignore_errors=True)
    return row


def company(results, tag):
    """Per set: its pairs alone against its pairs inside the mixed folder (permutation 0)."""
    mixed_pf = os.path.join(WORK, "mixed", "p0", f"pairs.{tag}.txt")
    if not os.path.exists(mixed_pf):
        return {}
    mixed_map = json.load(open(os.path.join(WORK, "mixed", "p0", "mapping.json")))
    in_mixed = original_pairs(mixed_pf, mixed_map)
    out = {}
    for label in nsl.SETS:
        alone_pf = os.path.join(WORK, label, "p0", f"pairs.{tag}.txt")
        if not os.path.exists(alone_pf):
            continue
        alone = original_pairs(alone_pf, json.load(open(os.path.join(WORK, label, "p0", "mapping.json"))))
        inside = {p for p in in_mixed if p[0][0] == label and p[1][0] == label}
        out[label] = {"alone": len(alone), "in_mixed": len(inside), "same": alone == inside,
                      "jaccard": round(len(alone & inside) / max(1, len(alone | inside)), 4)}
    return out


def table(results, perms, seeds):
    lines = ["Cells: registered photos per (name permutation, mapper seed); p0 = original names, odd = "
             "shuffled flat names, even ≥ 2 = shuffled names in sub-folders.", "",
             "| set | method | pairs / photo | " + " | ".join(f"p{p}: seeds " + "/".join(map(str, seeds)) for p in perms)
             + " | runs at best | edges vs p0 |", "|---|---|---|" + "---|" * len(perms) + "---|---|"]
    for label in sorted((k for k in results if not k.startswith("_")), key=lambda s: (s == "mixed", s)):
        res = results[label]
        for method in ("exhaustive", "exhaustive+start", "pairs", "pairs+start", "reconstruct"):
            cells, all_regs, ppi = [], [], set()
            for p in perms:
                rows = [res.get(f"p{p}/{method}_s{s}") for s in seeds]
                cells.append("/".join(str(r["registered"]) if r else "–" for r in rows))
                all_regs += [r["registered"] for r in rows if r]
                ppi |= {r["pairs_per_image"] for r in rows if r}
            if not all_regs:
                continue
            best = max(res.get(f"p{p}/exhaustive_s{s}", {"registered": 0})["registered"]
                       for p in perms for s in seeds)
            if label == "mixed" and best == 0:
                # Exhaustive matching of 110 photos takes over an hour here: its reference is the
                # sum of every set's best exhaustive count alone (no model ever mixed scenes).
                best = sum(max((v["registered"] for k, v in results.get(s, {}).items()
                                if "/exhaustive_s" in k), default=0) for s in nsl.SETS)
            if best == 0:
                # No exhaustive run to compare with (lund: exhaustive is fragile whatever it is
                # fed, 3 / 24 / 2 / 17 / 2 in docs/evaluation.md): the issue's own bar, 25 of 29.
                best = 25 if label == "opensfm_lund" else res["_images"]
            at_best = f"{sum(r >= best for r in all_regs)} of {len(all_regs)} (≥ {best})"
            edges = ""
            if method == "pairs+start":
                edges = "the pairs' matches, vop's printed start"
            if method == "exhaustive+start":
                edges = "every pair's matches, vop's printed start (the relaxed mapper, a fair baseline)"
            if method == "pairs":
                same = [res.get(f"p{p}/edges", {}).get("same") for p in perms[1:]]
                jac = [res.get(f"p{p}/edges", {}).get("jaccard") for p in perms[1:]]
                if all(x is not None for x in same):
                    edges = f"{sum(same)} of {len(same)} identical, Jaccard ≥ {min(jac):.2f}"
            ppi_s = "–" if not ppi else (f"{min(ppi):.2f}" if len(ppi) == 1 else f"{min(ppi):.2f}–{max(ppi):.2f}")
            if method == "exhaustive":
                ppi_s = f"{(res['_images'] - 1) / 2:.2f}"
            lines.append(f"| {label} ({res['_images']}) | {method} | {ppi_s} | " + " | ".join(cells)
                         + f" | {at_best} | {edges} |")
    comp = results.get("_company", {})
    if comp:
        lines += ["", "A set alone against the same set inside the mixed folder (p0, vop's pairs):", "",
                  "| set | pairs alone | pairs in the mixed folder | identical | Jaccard |", "|---|---|---|---|---|"]
        for label, c in sorted(comp.items()):
            lines.append(f"| {label} | {c['alone']} | {c['in_mixed']} | {'yes' if c['same'] else 'no'} | {c['jaccard']:.2f} |")
    return "\n".join(lines) + "\n"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=ce.DATA)
    ap.add_argument("--sets", default="all")
    ap.add_argument("--mixed", action="store_true")
    ap.add_argument("--perms", type=int, default=5)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--methods", default="exhaustive,pairs")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--edges-only", action="store_true", help="only vop's pairs under renaming, no mapping")
    ap.add_argument("--redo", action="store_true", help="rerun runs already in the JSON")
    ap.add_argument("--out", default=os.path.join(OUT, "name_matrix"))
    ap.add_argument("--merge", nargs="*", default=None,
                    help="write OUT.md from these results files (and OUT.json) together, run nothing")
    a = ap.parse_args()
    if a.merge is not None:
        merged = {}
        for f in [a.out + ".json", *a.merge]:
            for k, v in json.load(open(f)).items():
                if k.startswith("_") or isinstance(v, dict) and "_images" in v:
                    merged.setdefault(k, {}).update(v) if isinstance(v, dict) else merged.setdefault(k, v)
        ce.write_table(a.out + ".md", table(merged, list(range(a.perms)), list(range(a.seeds))))
        return
    sets = nsl.SETS if a.sets == "all" else [s for s in a.sets.split(",") if s]
    labels = [(s, [(s, os.path.join(a.data, s, "images"))]) for s in sets]
    if a.mixed:
        labels.append(("mixed", [(s, os.path.join(a.data, s, "images")) for s in nsl.SETS]))
    path = a.out + ".json"
    results = json.load(open(path)) if os.path.exists(path) else {}
    perms, seeds = list(range(a.perms)), list(range(a.seeds))
    tag = nsl.binary_tag(nsl.VOP)
    for label, src in labels:
        res = results.setdefault(label, {})
        reference = None
        for p in perms:
            work, images, base, mapping = prepare(label, src, p)
            scene_of = {k: v[0] for k, v in mapping.items()}
            res["_images"] = len(scene_of)
            pf = vop_pairs(work, images, a.threads)
            got = original_pairs(pf, mapping)
            if reference is None:
                reference = got
            res[f"p{p}/edges"] = {"pairs": len(got), "same": got == reference, "build": tag,
                                  "jaccard": round(len(got & reference) / max(1, len(got | reference)), 4)}
            print(f"{label} p{p}: {len(got)} pairs, same as p0: {got == reference}", flush=True)
            ce.write_json(path, results)
            if a.edges_only:
                continue
            for method in [m for m in a.methods.split(",") if m]:
                if method in ("pairs+start", "exhaustive+start") and not starts_of(pf):
                    continue
                for s in seeds:
                    key = f"p{p}/{method}_s{s}"
                    if key in res and not a.redo and (method == "exhaustive" or res[key].get("build") == tag):
                        continue
                    res[key] = run_cell(method, work, images, base, scene_of, pf, s, a.threads)
                    if method != "exhaustive":
                        res[key]["build"] = tag
                    r = res[key]
                    print(f"{label} {key}: {r['registered']} registered {r['models']}, {r['pairs']} pairs",
                          flush=True)
                    ce.write_json(path, results)
    if a.mixed:
        results["_company"] = company(results, tag)
        ce.write_json(path, results)
    ce.write_table(a.out + ".md", table(results, perms, seeds))


if __name__ == "__main__":
    main()
