#!/usr/bin/env python3
"""How far two feature caches of the same photos differ (docs/benchmarks.md).

    .venv/bin/python scripts/compare_features.py OLD_CACHE NEW_CACHE

Both folders hold `vop features --feature-cache` files of the same photos with the same settings,
from two extractors with the same detector (cache names differ with the extractor revision, so
files pair up by the positions of their first keypoints). Keypoints are paired by position and
scale (exact), then by the nearest orientation; prints how many pair up and the orientation and
descriptor differences (descriptors are unit vectors, L2 difference).
"""
import collections
import json
import os
import sys

import numpy as np


def load(path):
    b = open(path, "rb").read()
    hl = int.from_bytes(b[16:24], "little")
    n = json.loads(b[24:24 + hl])["keypoints"]
    o = 24 + hl
    k = np.frombuffer(b[o:o + n * 20], dtype="<f4").reshape(n, 5)
    d = np.frombuffer(b[o + n * 20:o + n * 20 + n * 512], dtype="<f4").reshape(n, 128)
    return k, d


def angle(a, b):
    return abs(((a - b + np.pi) % (2 * np.pi)) - np.pi)


def main(old, new):
    paired = total = n_old = n_new = 0
    ori, desc = [], []
    def key(k):
        return tuple(map(float, k[:8, :3].ravel()))

    news = {key(k): (k, d) for k, d in (load(os.path.join(new, f)) for f in sorted(os.listdir(new)))}
    for f in sorted(os.listdir(old)):
        ka, da = load(os.path.join(old, f))
        if key(ka) not in news:
            print(f"{f}: no file with the same keypoints in {new}")
            continue
        kb, db = news[key(ka)]
        n_old, n_new = n_old + len(ka), n_new + len(kb)
        at = collections.defaultdict(list)
        for j, k in enumerate(kb):
            at[(k[0], k[1], k[2])].append(j)
        for i, k in enumerate(ka):
            total += 1
            c = at.get((k[0], k[1], k[2]), [])
            if not c:
                continue
            j = min(c, key=lambda j: angle(kb[j][3], k[3]))
            paired += 1
            ori.append(angle(kb[j][3], k[3]))
            desc.append(np.linalg.norm(da[i] - db[j]))
    ori, desc = np.array(ori), np.array(desc)
    print(f"keypoints: old {n_old}, new {n_new}; old keypoints found in new: {paired} of {total}")
    print(f"orientation difference (rad): median {np.median(ori):.2e}, 99th percentile "
          f"{np.percentile(ori, 99):.2e}, largest {ori.max():.2e}")
    print(f"descriptor L2 difference: median {np.median(desc):.2e}, 99th percentile "
          f"{np.percentile(desc, 99):.2e}, largest {desc.max():.2e}")


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2])
