"""Images → vop.pairs → pycolmap matching → pycolmap mapping, in a few lines.

    pip install ./crates/vop-py pycolmap
    python examples/python_pipeline.py fixtures/fountain /tmp/fountain-sfm

COLMAP extracts its SIFT, matches only the pairs vop chose (instead of all N²/2), and the
incremental mapper reconstructs. Both RANSACs are seeded, so the run repeats exactly.
"""

import sys
from pathlib import Path

import pycolmap
import vop


def reconstruct(images: Path, out: Path, seed: int = 0) -> pycolmap.Reconstruction:
    out.mkdir(parents=True, exist_ok=True)
    db = out / "database.db"
    db.unlink(missing_ok=True)
    result = vop.pairs(images, out / "pairs.txt", seed=seed)  # the verified pair graph
    print(f"vop: {len(result.pairs)} pairs in {len(result.components)} components "
          f"({result.stats['ransac_runs']} RANSACs, {result.stats['naive_ransacs']} for all pairs)")
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.AUTO, device=pycolmap.Device.cpu)
    pairing = pycolmap.ImportedPairingOptions()
    pairing.match_list_path = out / "pairs.txt"
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = seed
    pycolmap.match_image_pairs(db, pairing_options=pairing, verification_options=verification,
                               device=pycolmap.Device.cpu)
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.random_seed = seed
    models = pycolmap.incremental_mapping(db, images, out / "sparse", options=mapping)
    best = max(models.values(), key=lambda r: r.num_reg_images())
    print(f"pycolmap: {best.num_reg_images()} of {len(list(images.glob('*.jpg')))} images registered, "
          f"{best.num_points3D()} points")
    return best


if __name__ == "__main__":
    reconstruct(Path(sys.argv[1]), Path(sys.argv[2]))
