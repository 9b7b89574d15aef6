#!/usr/bin/env python3
"""Builds the tiny ONNX fixture models of tests/detect_fixture.rs and their expected detections.

Each model takes images f32 [1,3,64,64] and returns a constant raw head (plus 0 x the input mean, so
that the input is really consumed) in one of the three layouts. The expected boxes are computed here
by an independent NumPy decoder (threshold, best class, class-aware greedy NMS, letterbox back to a
128x96 image), so the Rust decoder is checked against a second implementation, not against itself.

Usage: python3 scripts/detect_fixture.py [OUT_DIR]   (default tests/fixtures/detect)
"""
import json
import math
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

S = 64  # model input size
STRIDES = (8, 16, 32)
G = sum((S // s) ** 2 for s in STRIDES)  # 84 grid points
NC = 2
IMG_W, IMG_H = 128, 96  # test image: letterbox scale 0.5


def model(name, out_name, head, dynamic=False):
    """A model whose output is `head` (float32, shape [1, a, b]) + 0 * mean(input); `dynamic` makes
    the batch and the input size symbolic (the output then has one copy of `head` per image)."""
    in_shape = ["batch", 3, "height", "width"] if dynamic else [1, 3, S, S]
    out_shape = ["batch"] + list(head.shape[1:]) if dynamic else list(head.shape)
    inp = helper.make_tensor_value_info("images", TensorProto.FLOAT, in_shape)
    out = helper.make_tensor_value_info(out_name, TensorProto.FLOAT, out_shape)
    nodes = [
        helper.make_node("ReduceMean", ["images"], ["m"], axes=[1, 2, 3], keepdims=1),
        helper.make_node("Mul", ["m", "zero"], ["z"]),
        helper.make_node("Reshape", ["z", "shape3"], ["z3"]),
        helper.make_node("Add", ["head", "z3"], [out_name]),
    ]
    inits = [
        numpy_helper.from_array(head.astype(np.float32), "head"),
        numpy_helper.from_array(np.zeros((1,), np.float32), "zero"),
        numpy_helper.from_array(np.array([-1, 1, 1], np.int64), "shape3"),
    ]
    g = helper.make_graph(nodes, name, [inp], [out], inits)
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)], producer_name="citrus-loc detect_fixture.py")
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m


def xyxy(cx, cy, w, h):
    return [cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2]


def iou(a, b):
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    ua = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / ua if ua > 0 else 0.0


def postprocess(cands, conf=0.25, iou_t=0.45, classes=None, pad_x=0.0, pad_y=0.0, r=0.5):
    """cands: (box xyxy in model px, obj, class scores); returns expected detections in image px."""
    boxes = []
    for b, obj, cls in cands:
        best = None
        for c, s in enumerate(cls):
            if classes is not None and c not in classes:
                continue
            sc = obj * s
            if sc >= conf and (best is None or sc > best[1]):
                best = (c, sc)
        if best is not None and obj >= conf:
            boxes.append((b, best[1], best[0]))
    order = sorted(range(len(boxes)), key=lambda i: -boxes[i][1])  # stable: ties keep order
    keep = []
    for i in order:
        if all(not (boxes[k][2] == boxes[i][2] and iou(boxes[k][0], boxes[i][0]) > iou_t) for k in keep):
            keep.append(i)
    out = []
    for k in keep:
        b, s, c = boxes[k]
        x1 = min(max((b[0] - pad_x) / r, 0), IMG_W)
        y1 = min(max((b[1] - pad_y) / r, 0), IMG_H)
        x2 = min(max((b[2] - pad_x) / r, 0), IMG_W)
        y2 = min(max((b[3] - pad_y) / r, 0), IMG_H)
        if x2 > x1 and y2 > y1:
            out.append({"x": x1, "y": y1, "w": x2 - x1, "h": y2 - y1, "score": s, "class_id": c})
    return out


def main():
    out_dir = sys.argv[1] if len(sys.argv) > 1 else os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures", "detect")
    os.makedirs(out_dir, exist_ok=True)
    rng = np.random.default_rng(7)
    expected = {}

    # Decoded rows shared by yolov5 and yolov8: cx, cy, w, h (model px), obj, cls0, cls1.
    rows = [
        (20.0, 30.0, 10.0, 12.0, 0.9, 0.9, 0.1),  # kept, class 0, 0.81
        (21.0, 31.0, 10.0, 12.0, 0.9, 0.8, 0.1),  # suppressed by row 0 (IoU ~0.73)
        (21.0, 31.0, 10.0, 12.0, 0.9, 0.1, 0.7),  # same place, class 1: kept (class-aware)
        (45.0, 40.0, 8.0, 8.0, 0.5, 0.6, 0.2),  # kept, 0.30
        (45.0, 40.0, 8.0, 8.0, 0.2, 1.0, 1.0),  # objectness under 0.25: dropped
        (50.0, 5.0, 6.0, 6.0, 0.9, 0.9, 0.0),  # entirely in the top padding: clips away
        (62.0, 50.0, 10.0, 10.0, 0.8, 0.0, 0.5),  # crosses the right edge: clipped, class 1
    ]

    # yolov5: [1, 3G, 5+NC], low-score noise elsewhere.
    v5 = rng.uniform(0, 0.2, size=(1, 3 * G, 5 + NC)).astype(np.float32)
    v5[0, :, 0:4] = rng.uniform(1, 60, size=(3 * G, 4))
    idx5 = [3, 100, 101, 17, 250, 60, 200]
    for i, r in zip(idx5, rows):
        v5[0, i] = r
    onnx.save(model("v5", "output0", v5), os.path.join(out_dir, "tiny_yolov5.onnx"))
    cands = [(xyxy(*v5[0, i, :4].tolist()), float(v5[0, i, 4]), v5[0, i, 5:].tolist()) for i in range(3 * G)]
    # Centred letterbox of 128x96 into 64: scale 0.5, 64x48, pad_y 8.
    expected["yolov5"] = postprocess(cands, pad_y=8.0)
    expected["yolov5_class1"] = postprocess(cands, pad_y=8.0, classes=[1])
    expected["yolov5_bottom_right"] = postprocess(cands, pad_y=0.0)  # YOLOX-style padding

    # yolov8: [1, 4+NC, G], class score = the row's obj * cls so the same boxes come out.
    v8 = np.zeros((1, 4 + NC, G), np.float32)
    v8[0, 0:4] = rng.uniform(1, 60, size=(4, G))
    v8[0, 4:] = rng.uniform(0, 0.2, size=(NC, G))
    idx8 = [0, 5, 6, 40, 41, 70, 83]
    for i, r in zip(idx8, rows):
        v8[0, 0:4, i] = r[0:4]
        v8[0, 4:, i] = [r[4] * r[5], r[4] * r[6]]
    onnx.save(model("v8", "output0", v8), os.path.join(out_dir, "tiny_yolov8.onnx"))
    # The same head with a dynamic batch and input size (run at imgsz 64).
    onnx.save(model("v8dyn", "output0", v8, dynamic=True), os.path.join(out_dir, "tiny_yolov8_dynamic.onnx"))
    cands = [(xyxy(*v8[0, :4, i].tolist()), 1.0, v8[0, 4:, i].tolist()) for i in range(G)]
    expected["yolov8"] = postprocess(cands, pad_y=8.0)

    # yolox: [1, G, 5+NC] raw head; BottomRight letterbox: scale 0.5, no padding.
    vx = rng.uniform(-1, 1, size=(1, G, 5 + NC)).astype(np.float32)
    vx[0, :, 4:] = rng.uniform(0, 0.2, size=(G, 1 + NC))
    grid = []
    for s in STRIDES:
        n = S // s
        for gy in range(n):
            for gx in range(n):
                grid.append((gx, gy, s))
    picks = {
        9: (0.5, 0.5, math.log(2.0), math.log(1.5), 0.9, 0.9, 0.05),  # stride 8, gx 1, gy 1
        10: (0.0, 0.5, math.log(2.0), math.log(1.5), 0.85, 0.9, 0.05),  # overlaps 9: suppressed
        70: (0.0, 0.0, 0.0, 0.0, 0.7, 0.2, 0.8),  # stride 16, point 6 -> gx 2, gy 1
        83: (0.5, 0.5, math.log(0.5), 0.0, 0.6, 0.9, 0.1),  # stride 32, gx 1, gy 1
    }
    for i, r in picks.items():
        vx[0, i] = r
    onnx.save(model("yolox", "output", vx), os.path.join(out_dir, "tiny_yolox.onnx"))
    cands = []
    for i, (gx, gy, s) in enumerate(grid):
        o = vx[0, i].astype(np.float64)
        cands.append((xyxy((o[0] + gx) * s, (o[1] + gy) * s, math.exp(o[2]) * s, math.exp(o[3]) * s), float(vx[0, i, 4]), vx[0, i, 5:].tolist()))
    expected["yolox"] = postprocess(cands, pad_y=0.0)

    # An output that fits no format: [1, 10, 3].
    onnx.save(model("bad", "output", np.zeros((1, 10, 3), np.float32)), os.path.join(out_dir, "tiny_badshape.onnx"))

    with open(os.path.join(out_dir, "expected.json"), "w") as f:
        json.dump({"image": [IMG_W, IMG_H], "input": S, "expected": expected}, f, indent=1)
    print({k: len(v) for k, v in expected.items()})


if __name__ == "__main__":
    main()
