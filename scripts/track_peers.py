#!/usr/bin/env python3
"""The peers of `citrus-loc eval track`: py-motmetrics (MOTA, IDF1, ID switches) and TrackEval (HOTA)
on the same MOTChallenge files. Usage: track_peers.py TRUTH RESULTS; prints one JSON object."""
import json
import sys

import numpy as np

# py-motmetrics 1.4.0 calls np.asfarray, which NumPy 2 removed.
if not hasattr(np, "asfarray"):
    np.asfarray = lambda a, dtype=float: np.asarray(a, dtype=dtype)

import motmetrics as mm  # noqa: E402
from trackeval.metrics import HOTA  # noqa: E402


def read(path):
    rows = np.loadtxt(path, delimiter=",", ndmin=2)
    out = {}
    for r in rows:
        out.setdefault(int(r[0]), []).append((int(r[1]), r[2:6].astype(float)))
    return out


def iou(a, b):
    """IoU of boxes (x, y, w, h): rows of a against rows of b."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros((len(a), len(b)))
    a, b = np.asarray(a), np.asarray(b)
    ax1, ay1 = a[:, 0] + a[:, 2], a[:, 1] + a[:, 3]
    bx1, by1 = b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
    iw = np.clip(np.minimum(ax1[:, None], bx1[None]) - np.maximum(a[:, 0][:, None], b[:, 0][None]), 0, None)
    ih = np.clip(np.minimum(ay1[:, None], by1[None]) - np.maximum(a[:, 1][:, None], b[:, 1][None]), 0, None)
    inter = iw * ih
    union = (a[:, 2] * a[:, 3])[:, None] + (b[:, 2] * b[:, 3])[None] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1), 0.0)


def main():
    gt, hyp = read(sys.argv[1]), read(sys.argv[2])
    frames = sorted(set(gt) | set(hyp))
    acc = mm.MOTAccumulator(auto_id=True)
    for f in frames:
        g, h = gt.get(f, []), hyp.get(f, [])
        d = mm.distances.iou_matrix([b for _, b in g], [b for _, b in h], max_iou=0.5)
        acc.update([i for i, _ in g], [i for i, _ in h], d)
    s = mm.metrics.create().compute(acc, metrics=["mota", "idf1", "num_switches"], name="x")
    gt_ids = sorted({i for v in gt.values() for i, _ in v})
    hyp_ids = sorted({i for v in hyp.values() for i, _ in v})
    gix = {k: n for n, k in enumerate(gt_ids)}
    hix = {k: n for n, k in enumerate(hyp_ids)}
    data = {
        "num_timesteps": len(frames),
        "num_gt_ids": len(gt_ids),
        "num_tracker_ids": len(hyp_ids),
        "num_gt_dets": sum(len(v) for v in gt.values()),
        "num_tracker_dets": sum(len(v) for v in hyp.values()),
        "gt_ids": [np.array([gix[i] for i, _ in gt.get(f, [])], dtype=int) for f in frames],
        "tracker_ids": [np.array([hix[i] for i, _ in hyp.get(f, [])], dtype=int) for f in frames],
        "similarity_scores": [iou([b for _, b in gt.get(f, [])], [b for _, b in hyp.get(f, [])]) for f in frames],
    }
    hota = HOTA().eval_sequence(data)
    print(json.dumps({
        "mota": float(s["mota"].iloc[0]),
        "idf1": float(s["idf1"].iloc[0]),
        "id_switches": int(s["num_switches"].iloc[0]),
        "hota": float(np.mean(hota["HOTA"])),
        "det_a": float(np.mean(hota["DetA"])),
        "ass_a": float(np.mean(hota["AssA"])),
    }))


if __name__ == "__main__":
    main()
