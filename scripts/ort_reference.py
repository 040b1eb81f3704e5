#!/usr/bin/env python3
"""Reference outputs of onnxruntime-python: reads raw little-endian f32 input [B,3,224,224] from
IN, runs MODEL, writes patches then global (raw f32) to OUT. Used by the Rust ONNX test."""
import sys

import numpy as np
import onnxruntime as ort

model, inp, out, batch = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
x = np.fromfile(inp, dtype="<f4").reshape(batch, 3, 224, 224)
s = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
patches, glob = s.run(["patches", "global"], {"image": x})
with open(out, "wb") as f:
    f.write(np.ascontiguousarray(patches, dtype="<f4").tobytes())
    f.write(np.ascontiguousarray(glob, dtype="<f4").tobytes())
