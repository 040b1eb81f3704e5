#!/usr/bin/env python3
"""A large collection generated from the shared photos, whose overlaps are known by construction.

    .venv/bin/python -m eval.scale_collection --views 1000 --out eval/work/scale/v1000 [--seed 0]

writes OUT/images/v*.jpg and OUT/truth.json. Each view is cut from one of the 110 photos of the
six shared sets (a seeded order of the photos, each giving views / 110 of them in turn): a seeded crop window of
45–85 % of the photo's area at a small rotation (± 6°), rescaled to a longest side of 640–1024 px,
with seeded brightness, contrast and gamma, saved as JPEG at quality 80–95 without EXIF. Views
are named ``v00000.jpg`` … in a seeded order that says nothing about their source.

``truth.json`` records every view's scene (its set), source photo and crop corners in the source
photo's pixels. What the construction knows: two views cut from one photo overlap where their
windows do; views of one scene overlap through the scene (as the real sets do); views of two
scenes never overlap. So the collection measures how vop's cost and memory grow with N, whether
a component ever mixes scenes, and whether the views of one photo ever split. It does **not**
measure ranking quality on real variety — most of its overlap is between crops of the same photo,
far easier than two real photos — which the real sets measure (docs/evaluation.md).

The same seed and size give the same bytes (Pillow's JPEG encoder is deterministic).
"""
import argparse
import json
import math
import os
import random

from PIL import Image, ImageEnhance

from eval.common import DATA, write_json

SETS = ["strecha_fountain_p11", "strecha_herzjesu_p25", "hloc_sacre_coeur", "opensfm_lund",
        "drone_brighton", "drone_palm_desert"]


def sources():
    """(scene, path) of every shared photo, in a fixed order."""
    out = []
    for s in SETS:
        d = os.path.join(DATA, s, "images")
        for f in sorted(os.listdir(d)):
            if f.lower().endswith((".jpg", ".jpeg", ".png")):
                out.append((s, os.path.join(d, f)))
    return out


def window(rng, w, h):
    """A rotated crop window inside a w × h photo: centre, size, angle, and its four corners."""
    for _ in range(1000):
        area = rng.uniform(0.45, 0.85)
        aspect = rng.uniform(0.8, 1.25) * w / h
        cw = math.sqrt(area * w * h * aspect)
        ch = cw / aspect
        angle = math.radians(rng.uniform(-6.0, 6.0))
        cx = rng.uniform(0, w)
        cy = rng.uniform(0, h)
        c, s = math.cos(angle), math.sin(angle)
        corners = [(cx + c * dx - s * dy, cy + s * dx + c * dy)
                   for dx, dy in ((-cw / 2, -ch / 2), (cw / 2, -ch / 2),
                                  (cw / 2, ch / 2), (-cw / 2, ch / 2))]
        if all(0 <= x <= w and 0 <= y <= h for x, y in corners):
            return cx, cy, cw, ch, angle, corners
    raise RuntimeError(f"no crop window fits a {w}x{h} photo")


def cut(img, rng):
    """One view of `img` and its corners in the source's pixels."""
    w, h = img.size
    cx, cy, cw, ch, angle, corners = window(rng, w, h)
    side = rng.randint(640, 1024)
    scale = side / max(cw, ch)
    ow, oh = max(1, round(cw * scale)), max(1, round(ch * scale))
    # Output pixel (u, v) ↦ source (x, y): rotate about the window's centre, then translate.
    c, s = math.cos(angle), math.sin(angle)
    a, b = c / scale, -s / scale
    d, e = s / scale, c / scale
    x0 = cx - (a * ow / 2 + b * oh / 2)
    y0 = cy - (d * ow / 2 + e * oh / 2)
    view = img.transform((ow, oh), Image.Transform.AFFINE, (a, b, x0, d, e, y0),
                         resample=Image.Resampling.BICUBIC)
    view = ImageEnhance.Brightness(view).enhance(rng.uniform(0.8, 1.2))
    view = ImageEnhance.Contrast(view).enhance(rng.uniform(0.8, 1.2))
    gamma = rng.uniform(0.8, 1.25)
    view = view.point([min(255, round(255 * (i / 255) ** gamma)) for i in range(256)] * 3)
    return view, corners, rng.randint(80, 95)


def generate(n, out, seed=0):
    """Writes `n` views and truth.json into `out`; returns the truth."""
    images = os.path.join(out, "images")
    os.makedirs(images, exist_ok=True)
    rng = random.Random(seed)
    src = sources()
    order = list(range(len(src)))
    rng.shuffle(order)
    names = [f"v{k:05d}.jpg" for k in range(n)]
    rng.shuffle(names)
    views = []
    cache = {}
    for k in range(n):
        scene, path = src[order[k * len(src) // n]]
        if path not in cache:
            cache = {path: Image.open(path).convert("RGB")}
        img = cache[path]
        vrng = random.Random(f"{seed}:{k}")
        view, corners, quality = cut(img, vrng)
        name = names[k]
        dst = os.path.join(images, name)
        tmp = dst + ".tmp"
        view.save(tmp, "JPEG", quality=quality)
        os.replace(tmp, dst)
        views.append({"name": name, "scene": scene, "photo": os.path.basename(path),
                      "corners": [[round(x, 2), round(y, 2)] for x, y in corners],
                      "size": list(view.size)})
    truth = {"format": "vop-scale-truth", "version": 1, "seed": seed, "views": views}
    write_json(os.path.join(out, "truth.json"), truth)
    return truth


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--views", type=int, required=True)
    p.add_argument("--out", required=True, help="folder for the views and truth.json")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    truth = generate(a.views, a.out, a.seed)
    print(f"{len(truth['views'])} views in {a.out}")


if __name__ == "__main__":
    main()
