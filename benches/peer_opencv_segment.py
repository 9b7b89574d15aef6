#!/usr/bin/env python3
"""The segmentation chain through OpenCV, on the same frame, crops and parameters as
benches/segment.rs: cvtColor YCrCb, Cr - Cb, Otsu, open + close (ellipse, size scaled with the box),
flood-fill hole filling, largest 8-connected component, convexHull + fillConvexPoly.

usage: peer_opencv_segment.py CASE.png CASE.json [repeats]   prints the median ms of the whole batch.
"""
import json
import math
import sys
import time

import cv2
import numpy as np


def element_size(w, h):
    s = int(math.floor(min(w, h) / 20.0 + 0.5))
    if s % 2 == 0:
        s += 1
    return min(max(s, 3), 21)


def crop_rect(b, margin, fw, fh):
    mx, my = b["w"] * margin, b["h"] * margin
    x0 = max(math.floor(b["x"] - mx), 0)
    y0 = max(math.floor(b["y"] - my), 0)
    x1 = min(math.ceil(b["x"] + b["w"] + mx), fw)
    y1 = min(math.ceil(b["y"] + b["h"] + my), fh)
    return int(x0), int(y0), int(x1), int(y1)


def chain(rgb, box, margin=0.10):
    h, w = rgb.shape[:2]
    x0, y0, x1, y1 = crop_rect(box, margin, w, h)
    crop = rgb[y0:y1, x0:x1]
    ycc = cv2.cvtColor(crop, cv2.COLOR_RGB2YCrCb)
    m = cv2.subtract(ycc[..., 1], ycc[..., 2])  # saturates at 0 like clamp(Cr - Cb, 0, 255)
    t, mask = cv2.threshold(m, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    k = element_size(int(math.floor(box["w"] + 0.5)), int(math.floor(box["h"] + 0.5)))
    el = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, el)
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, el)
    ch, cw = mask.shape
    pad = cv2.copyMakeBorder(mask, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    ff = np.zeros((ch + 4, cw + 4), np.uint8)
    cv2.floodFill(pad, ff, (0, 0), 255, flags=4)
    mask = cv2.bitwise_or(mask, cv2.bitwise_not(pad)[1:-1, 1:-1])
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    hull_mask = np.zeros_like(mask)
    if n > 1:
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        region = (labels == best).astype(np.uint8) * 255
        hull = cv2.convexHull(cv2.findNonZero(region))
        cv2.fillConvexPoly(hull_mask, hull, 255)
    else:
        region = mask
    return t, region, hull_mask


def main():
    img, boxes_file = sys.argv[1], sys.argv[2]
    reps = int(sys.argv[3]) if len(sys.argv) > 3 else 30
    rgb = cv2.cvtColor(cv2.imread(img), cv2.COLOR_BGR2RGB)
    boxes = json.load(open(boxes_file))
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = [chain(rgb, b) for b in boxes]
        times.append((time.perf_counter() - t0) * 1e3)
    print(json.dumps({"median_ms": float(np.median(times)), "reps": reps, "boxes": len(boxes), "t": [int(o[0]) for o in out],
                      "cv2": cv2.__version__, "threads": cv2.getNumThreads()}))


if __name__ == "__main__":
    main()
