"""``python -m vop reconstruct IMAGES OUT [options]``: the command-line twin of
:func:`vop.reconstruct` (needs pycolmap: ``pip install 'vop-sfm[colmap]'``), with the same options.
The other commands are the ``vop`` binary's (``cargo install --path crates/vop-cli``) or, in
Python, :func:`vop.pairs` and its siblings."""

from __future__ import annotations

import argparse
import json
import logging
import sys

import vop


def _key_value(text: str) -> tuple[str, object]:
    """``KEY=VALUE``, the value read as JSON where it parses (numbers, true/false), else text."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"{text!r}: expected KEY=VALUE")
    key = key.replace("-", "_")
    try:
        return key, json.loads(value)
    except ValueError:
        return key, value


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m vop reconstruct", description=vop.reconstruct.__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("images", help="folder of photos (sub-folders included)")
    ap.add_argument("output", help="output folder: sparse/K per scene, database.db, pairs.txt, scenes.csv, "
                                   "reconstruct.json; calling again adds new photos, or does nothing")
    ap.add_argument("--seed", type=int, default=0, help="vop's, COLMAP's RANSAC and mapper seed")
    ap.add_argument("--matcher", choices=["colmap", "vop"], default="colmap",
                    help="colmap: COLMAP SIFT matched on vop's pairs; vop: vop's own verified matches")
    ap.add_argument("--mapper", choices=["incremental", "global"], default="incremental",
                    help="COLMAP's incremental mapper (continued each round) or the global one (GLOMAP)")
    ap.add_argument("--relax", choices=["auto", "never", "always"], default="auto",
                    help="lower the mapper's floors for a scene that cannot start or stalls (checked before kept)")
    ap.add_argument("--threads", type=int, default=0,
                    help="threads, 0 = all cores (COLMAP's mapper is reproducible on 1 only)")
    ap.add_argument("--device", choices=["auto", "cpu", "cuda"], default="auto", help="COLMAP's SIFT and matcher device")
    ap.add_argument("--database", help="a COLMAP database with the photos' features to start from (never modified)")
    ap.add_argument("--max-features", type=int, default=8192, help="SIFT features per photo")
    ap.add_argument("--camera-model", help="COLMAP camera model of the photos (e.g. OPENCV); default SIMPLE_RADIAL")
    ap.add_argument("--single-camera", action="store_true", help="all photos share one camera")
    ap.add_argument("--top-k", type=int, default=10, help="candidates per photo vop ranks")
    ap.add_argument("--max-rounds", type=int, default=6, help="rounds of the closed loop")
    ap.add_argument("--pairs-per-round", type=int, default=2, help="new pairs per unregistered photo and round")
    ap.add_argument("--max-pairs-per-image", type=float, default=3.0, help="bound on all matched pairs / photos")
    ap.add_argument("--mapper-option", action="append", default=[], type=_key_value, metavar="KEY=VALUE",
                    help="a pycolmap mapper option, dotted (mapper.init_min_num_inliers=50); repeatable")
    ap.add_argument("--pairs-option", action="append", default=[], type=_key_value, metavar="KEY=VALUE",
                    help="a `vop pairs` flag as a keyword (min_inliers=30, gps=off); repeatable")
    ap.add_argument("--overwrite", action="store_true", help="start over when the folder holds another call's output")
    ap.add_argument("--keep-work", action="store_true", help="keep vop's work folder (OUTPUT/vop)")
    ap.add_argument("--keep-partial", action="store_true", help="write each scene's other models to OUTPUT/partial")
    ap.add_argument("-v", "--verbose", action="store_true", help="log each scene and round, and COLMAP's own lines")
    return ap


def _reconstruct(argv: list[str]) -> int:
    a = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO if a.verbose else logging.WARNING, format="%(message)s")
    try:
        res = vop.reconstruct(a.images, a.output, seed=a.seed, matcher=a.matcher, mapper=a.mapper, relax=a.relax,
                              threads=a.threads, device=a.device, database=a.database, max_features=a.max_features,
                              camera_model=a.camera_model, single_camera=a.single_camera, top_k=a.top_k,
                              max_rounds=a.max_rounds, pairs_per_round=a.pairs_per_round,
                              max_pairs_per_image=a.max_pairs_per_image,
                              mapper_options=dict(a.mapper_option) or None, overwrite=a.overwrite,
                              keep_work=a.keep_work, keep_partial=a.keep_partial, quiet=not a.verbose,
                              **dict(a.pairs_option))
    except vop.VopError as e:
        print(f"error: {e}", file=sys.stderr)
        return getattr(e, "code", 1)
    models = ", ".join(f"{k}: {m.num_reg_images()}" for k, m in sorted(res.scenes.items()))
    did = {"same": "nothing changed, nothing computed", "add": "photos added",
           "fresh": f"{len(res.rounds)} loop rounds"}[res.did]
    print(f"{res.registered} photos registered in {len(res.scenes)} scenes ({models}); "
          f"{res.matched_pairs} pairs matched; {did}; {a.output}/sparse")
    return 0


def main(argv: list[str]) -> int:
    if argv[:1] == ["reconstruct"]:
        return _reconstruct(argv[1:])
    print("usage: python -m vop reconstruct IMAGES OUT [options]  (the other commands: the `vop` binary, "
          "or vop.pairs / vop.index / … in Python)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
