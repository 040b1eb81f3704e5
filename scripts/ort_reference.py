#!/usr/bin/env python3
"""Reference outputs of onnxruntime-python: reads raw little-endian f32 input [B,3,224,224] from
IN, runs MODEL, writes patches then global (raw f32) to OUT. Used by the Rust ONNX test.

When the model takes `centres` [B,256,2], SIZES (one "content_width content_height" line per
image) gives each image's resized content size and the centres are computed here, directly from
the reference formula: patch j's centre at j*14 + 7.5 px, minus [w, h]/2, over max(w, h)/2."""
import sys

import numpy as np
import onnxruntime as ort

model, inp, out, batch = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
sizes = sys.argv[5] if len(sys.argv) > 5 else None
x = np.fromfile(inp, dtype="<f4").reshape(batch, 3, 224, 224)
s = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
feeds = {"image": x}
if any(i.name == "centres" for i in s.get_inputs()):
    if sizes is None:
        sys.exit("ort_reference: the model takes `centres`: pass the content sizes")
    cs = []
    for line in open(sizes):
        w, h = map(float, line.split())
        c = np.arange(16) * 14 + 7.5
        gx, gy = np.meshgrid(c, c)
        cs.append(np.stack([(gx.ravel() - w / 2) / (max(w, h) / 2), (gy.ravel() - h / 2) / (max(w, h) / 2)], 1))
    feeds["centres"] = np.asarray(cs, np.float32)
patches, glob = s.run(["patches", "global"], feeds)
with open(out, "wb") as f:
    f.write(np.ascontiguousarray(patches, dtype="<f4").tobytes())
    f.write(np.ascontiguousarray(glob, dtype="<f4").tobytes())
