#!/usr/bin/env python3
"""Expected results of the segmentation stages from OpenCV, stored as small files in tests/data/opencv.

Run from the repository root: python3 scripts/opencv_goldens.py
Needs opencv-python-headless and numpy. The inputs are generated here (fixed seed) and stored beside
the answers, so the Rust tests read both and never need Python.
"""
import json
import os
import sys

import cv2
import numpy as np

OUT = os.path.join("tests", "data", "opencv")
os.makedirs(OUT, exist_ok=True)
rng = np.random.default_rng(20221013)
cases = []


def save_gray(name, img):
    cv2.imwrite(os.path.join(OUT, name), img)
    return name


def save_rgb(name, rgb):
    cv2.imwrite(os.path.join(OUT, name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return name


def orchard_like(h, w):
    img = np.stack([rng.integers(20, 90, (h, w)), rng.integers(60, 160, (h, w)), rng.integers(10, 80, (h, w))], -1)
    for _ in range(rng.integers(1, 5)):
        cy, cx, r = rng.integers(0, h), rng.integers(0, w), rng.integers(1, max(2, min(h, w) // 2))
        yy, xx = np.ogrid[:h, :w]
        d = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
        img[d] = np.stack([rng.integers(200, 256, d.sum()), rng.integers(90, 170, d.sum()), rng.integers(0, 60, d.sum())], -1)
    return img.astype(np.uint8)


# Cr-Cb map and Otsu: odd sizes, structured content, and 65536 random colours.
inputs = [(1, 1), (2, 3), (23, 37), (48, 64), (97, 131)]
for i, (h, w) in enumerate(inputs):
    rgb = orchard_like(h, w)
    ycrcb = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb).astype(np.int32)
    m = np.clip(ycrcb[..., 1] - ycrcb[..., 2], 0, 255).astype(np.uint8)
    t, _ = cv2.threshold(m, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    cases.append({"kind": "crcb", "rgb": save_rgb(f"crcb{i}_rgb.png", rgb), "m": save_gray(f"crcb{i}_m.png", m), "t": int(t)})
rgb = rng.integers(0, 256, (256, 256, 3)).astype(np.uint8)
ycrcb = cv2.cvtColor(rgb, cv2.COLOR_RGB2YCrCb).astype(np.int32)
m = np.clip(ycrcb[..., 1] - ycrcb[..., 2], 0, 255).astype(np.uint8)
t, _ = cv2.threshold(m, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
cases.append({"kind": "crcb", "rgb": save_rgb("crcb_random_rgb.png", rgb), "m": save_gray("crcb_random_m.png", m), "t": int(t)})

# Otsu on awkward histograms: two levels (ties over a whole range), a single level, sparse spikes.
for i, vals in enumerate([[10, 200], [77], [0, 255, 128], [3, 4, 5, 250, 251]]):
    m = rng.choice(np.array(vals, dtype=np.uint8), size=(31, 17))
    t, _ = cv2.threshold(m, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    cases.append({"kind": "otsu", "m": save_gray(f"otsu{i}_m.png", m), "t": int(t)})

# Morphology on binary masks: every op, shape, several sizes and iterations.
ops = {"erode": cv2.MORPH_ERODE, "dilate": cv2.MORPH_DILATE, "open": cv2.MORPH_OPEN, "close": cv2.MORPH_CLOSE}
shapes = {"rect": cv2.MORPH_RECT, "cross": cv2.MORPH_CROSS, "ellipse": cv2.MORPH_ELLIPSE}
for mi, (h, w) in enumerate([(23, 37), (48, 64)]):
    mask = (rng.random((h, w)) < 0.55).astype(np.uint8) * 255
    mask_name = save_gray(f"morph{mi}_in.png", mask)
    for op, cop in ops.items():
        for shape, cshape in shapes.items():
            for k in [1, 3, 5, 9, 15]:
                for it in [1, 2]:
                    el = cv2.getStructuringElement(cshape, (k, k))
                    out = cv2.morphologyEx(mask, cop, el, iterations=it)
                    name = save_gray(f"morph{mi}_{op}_{shape}_{k}_{it}.png", out)
                    cases.append({"kind": "morph", "in": mask_name, "op": op, "shape": shape, "size": k, "iterations": it, "out": name})
# Non-square elements: cv2.getStructuringElement with width != height.
for shape, cshape in shapes.items():
    for kw, kh in [(7, 3), (3, 7), (5, 9)]:
        el = cv2.getStructuringElement(cshape, (kw, kh))
        cases.append({"kind": "element", "shape": shape, "width": kw, "height": kh, "matrix": el.flatten().tolist()})

# Hole fill: flood fill (4-connected) of the background from a one-pixel padding.
for fi, (h, w) in enumerate([(23, 37), (48, 64), (5, 5)]):
    mask = (rng.random((h, w)) < 0.6).astype(np.uint8) * 255
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    pad = cv2.copyMakeBorder(mask, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    flood = pad.copy()
    ffmask = np.zeros((h + 4, w + 4), np.uint8)
    cv2.floodFill(flood, ffmask, (0, 0), 255, flags=4)
    holes = cv2.bitwise_not(flood)[1:-1, 1:-1]
    filled = cv2.bitwise_or(mask, holes)
    cases.append({"kind": "fill", "in": save_gray(f"fill{fi}_in.png", mask), "out": save_gray(f"fill{fi}_out.png", filled)})

# Main region and convex hull: largest 8-connected component, convexHull, fillConvexPoly.
for hi, (h, w) in enumerate([(23, 37), (48, 64), (97, 131)]):
    blob = np.zeros((h, w), np.uint8)
    for _ in range(3):
        cy, cx = rng.integers(0, h), rng.integers(0, w)
        ax, ay = rng.integers(1, max(2, w // 3)), rng.integers(1, max(2, h // 3))
        cv2.ellipse(blob, (int(cx), int(cy)), (int(ax), int(ay)), float(rng.integers(0, 180)), 0, 360, 255, -1)
    blob[rng.random((h, w)) < 0.05] = 0
    n, labels, stats, _ = cv2.connectedComponentsWithStats(blob, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    if len(areas) == 0:
        continue
    best = 1 + int(np.argmax(areas))
    unique = int((areas == areas.max()).sum()) == 1
    region = (labels == best).astype(np.uint8) * 255
    pts = cv2.findNonZero(region)
    hull = cv2.convexHull(pts)
    poly = np.zeros_like(region)
    cv2.fillConvexPoly(poly, hull, 255)
    cases.append({
        "kind": "hull",
        "in": save_gray(f"hull{hi}_in.png", blob),
        "region": save_gray(f"hull{hi}_region.png", region),
        "region_unique": unique,
        "hull": hull.reshape(-1, 2).tolist(),
        "fill": save_gray(f"hull{hi}_fill.png", poly),
    })

with open(os.path.join(OUT, "cases.json"), "w") as f:
    json.dump({"opencv": cv2.__version__, "cases": cases}, f, indent=1)
print(f"{len(cases)} cases from OpenCV {cv2.__version__} in {OUT}", file=sys.stderr)
