"""The `vop-sfm` wheel in a fresh virtual environment that holds nothing else (numpy comes with it
as its one dependency): it imports, runs the pipeline, and agrees with the `vop` binary byte for
byte. scripts/test builds the wheel with build isolation, as `pip install ./crates/vop-py` does,
and runs this file with that venv's Python:

    FRESH/bin/python tests/e2e/fresh_wheel.py     (VOP_BIN: the binary to agree with)
"""
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import vop
from tests.e2e import check

ROOT = Path(__file__).resolve().parents[2]
VOP = os.environ["VOP_BIN"]


def main():
    site = Path(vop.__file__).resolve()
    check(not str(site).startswith(str(ROOT / "crates")), f"vop imported from the source tree: {site}")
    extras = subprocess.run([sys.executable, "-m", "pip", "list", "--format=freeze"], capture_output=True,
                            text=True, check=True).stdout.split()
    names = sorted(line.split("==")[0].lower() for line in extras)
    check(set(names) <= {"vop-sfm", "vop_sfm", "numpy", "pip", "setuptools", "wheel"}, names)
    images = ROOT / "fixtures" / "fountain"
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        r = vop.pairs(images, tmp / "py.txt", seed=3)
        subprocess.run([VOP, "-q", "--seed", "3", "pairs", str(images), "--out", str(tmp / "cli.txt")], check=True)
        check((tmp / "py.txt").read_bytes() == (tmp / "cli.txt").read_bytes(), "wheel and binary differ")
        check(r.pairs and r.stats["ransac_runs"] > 0)
        try:
            vop.pairs(images, tmp / "x.txt", min_inlier=30)
        except vop.VopError as e:
            check(e.code == 1 and "min_inlier" in str(e))
        else:
            raise AssertionError("an unknown keyword was accepted")
    print(f"fresh_wheel: vop-sfm {vop.__version__} from {site.parent} ({', '.join(names)}) agrees with the binary")


if __name__ == "__main__":
    main()
