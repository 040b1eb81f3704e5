#!/usr/bin/env python3
"""The export script reads the authors' head checkpoint by its real tensor names, strictly.

    .venv/bin/python -m tests.e2e.export_head

CI has no torch, so this test writes checkpoints in torch's zip format itself (a test-only writer:
`archive/data.pkl` pickled with torch's tensor-rebuild references and persistent storage ids,
`archive/data/<key>` raw little-endian bytes, `archive/version`), nested under "model" as the
glue-factory training state `checkpoint_best.tar` is, with the authors' key names and shapes plus
optimizer state and a config object. It then checks that `export_onnx.py --check-head` and
`read_checkpoint` + `map_head`
- find the eight head tensors with the authors' values, bit for bit;
- refuse a checkpoint with a head tensor missing, an unused `matcher.` tensor, a misshapen tensor,
  or the old `head.`-prefixed naming (which the previous script matched to nothing and exported
  with random weights).
"""
import collections
import os
import pickle
import subprocess
import sys
import tempfile
import types
import zipfile

import numpy as np

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
from scripts import export_onnx
from tests.e2e import check

SHAPES = {
    "matcher.input_proj.weight": (256, 1024),
    "matcher.input_proj.bias": (256,),
    "matcher.keypoint_encoder.0.weight": (512, 2),
    "matcher.keypoint_encoder.0.bias": (512,),
    "matcher.keypoint_encoder.1.weight": (512,),
    "matcher.keypoint_encoder.1.bias": (512,),
    "matcher.keypoint_encoder.4.weight": (256, 512),
    "matcher.keypoint_encoder.4.bias": (256,),
}


def write_torch_zip(path, obj):
    """torch.save's zip layout, written without torch: fake `torch` modules make pickle emit the
    same GLOBAL references torch does (torch._utils._rebuild_tensor_v2, torch.FloatStorage)."""
    torch = types.ModuleType("torch")
    utils = types.ModuleType("torch._utils")

    def _rebuild_tensor_v2(*a):  # never called while writing
        raise AssertionError

    _rebuild_tensor_v2.__module__ = "torch._utils"
    _rebuild_tensor_v2.__qualname__ = "_rebuild_tensor_v2"
    utils._rebuild_tensor_v2 = _rebuild_tensor_v2
    FloatStorage = type("FloatStorage", (), {"__module__": "torch", "__qualname__": "FloatStorage"})
    torch.FloatStorage, torch._utils = FloatStorage, utils
    storages = []

    class Tensor:
        def __init__(self, a):
            self.a = np.ascontiguousarray(a, np.float32)

        def __reduce__(self):
            key = str(len(storages))
            storages.append((key, self.a))
            stride = tuple(s // 4 for s in self.a.strides)
            return (_rebuild_tensor_v2, (("storage", key, self.a.size), 0, self.a.shape, stride, False,
                                         collections.OrderedDict()))

    class P(pickle.Pickler):
        def persistent_id(self, o):
            if isinstance(o, tuple) and len(o) == 3 and o and o[0] == "storage":
                return ("storage", FloatStorage, o[1], "cpu", o[2])
            return None

    def wrap(o):
        if isinstance(o, np.ndarray):
            return Tensor(o)
        if isinstance(o, dict):
            return {k: wrap(v) for k, v in o.items()}
        return o

    saved = {k: sys.modules.get(k) for k in ("torch", "torch._utils")}
    sys.modules["torch"], sys.modules["torch._utils"] = torch, utils
    try:
        import io
        buf = io.BytesIO()
        P(buf, protocol=2).dump(wrap(obj))
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("archive/data.pkl", buf.getvalue())
        z.writestr("archive/byteorder", "little")
        z.writestr("archive/version", "3\n")
        for key, a in storages:
            z.writestr(f"archive/data/{key}", a.astype("<f4").tobytes())


class Conf:  # stands for the OmegaConf training config pickled next to the weights
    def __init__(self):
        self.lr = 1e-4


def checkpoint(rng, edit=None):
    model = {k: rng.standard_normal(s).astype(np.float32) for k, s in SHAPES.items()}
    model["extractor.backbone.blocks.0.weight"] = rng.standard_normal((4, 4)).astype(np.float32)
    if edit:
        edit(model)
    return {"model": model, "optimizer": {"state": {}, "lr": 1e-4}, "conf": Conf(), "epoch": 29}


def check_head(path):
    return subprocess.run([sys.executable, os.path.join(ROOT, "scripts", "export_onnx.py"), "--check-head", path],
                          capture_output=True, text=True)


def main():
    rng = np.random.default_rng(3)
    with tempfile.TemporaryDirectory() as d:
        good = checkpoint(rng)
        p = os.path.join(d, "checkpoint_best.tar")
        write_torch_zip(p, good)
        state = export_onnx.read_checkpoint(p)
        mapped = export_onnx.map_head(state)
        for k, (name, _) in export_onnx.HEAD_KEYS.items():
            check(np.array_equal(mapped[name], good["model"][k]), k)
        r = check_head(p)
        check(r.returncode == 0 and "VOP head found" in r.stdout, r.stdout + r.stderr)
        print("export_head: the authors' key names load bit-exact (8 tensors, "
              f"{sum(int(np.prod(s)) for s in SHAPES.values())} parameters)")

        def drop(m):
            del m["matcher.keypoint_encoder.4.bias"]

        def extra(m):
            m["matcher.keypoint_encoder.7.weight"] = np.zeros((3,), np.float32)

        def shape(m):
            m["matcher.input_proj.weight"] = np.zeros((256, 768), np.float32)

        def old_names(m):
            for k in list(m):
                if k.startswith("matcher."):
                    m["head." + k[len("matcher."):]] = m.pop(k)

        for label, edit, needle in [("missing tensor", drop, "keypoint_encoder.4.bias"),
                                    ("unused tensor", extra, "keypoint_encoder.7.weight"),
                                    ("wrong shape", shape, "[256, 768]"),
                                    ("head.-prefixed names", old_names, "missing")]:
            q = os.path.join(d, f"{label}.tar")
            write_torch_zip(q, checkpoint(rng, edit))
            r = check_head(q)
            err = r.stderr.strip()
            check(r.returncode != 0 and needle in err and len(err.splitlines()) == 1, (label, err))
            print(f"export_head: refused ({label}): {err[:110]}…")
    print("export_head: ok")


if __name__ == "__main__":
    main()
