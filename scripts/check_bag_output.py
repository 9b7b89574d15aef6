#!/usr/bin/env python3
"""Decodes OUT/detections.mcap with `mcap_ros2.reader` (the schemas embedded in the file, no ROS
packages) and checks it against the frame JSON files of OUT: per frame one
vision_msgs/msg/Detection3DArray on /citrus_loc/detections and one visualization_msgs/msg/MarkerArray
on /citrus_loc/markers, stamped with the frame's stamp_ns and frame_id; per located fruit
bbox.center = centre_mm / 1000 and bbox.size = (d_x, d_y, d_z) / 1000 (metres), results[0] the class
and score; a LINE_LIST box of 12 edges in the Fig. 12 colours and a text label per fruit.

    python3 scripts/check_bag_output.py OUT [--frames N]

Prints a JSON report (frames, detections, max errors in m) and exits 1 on the first mismatch.
"""

import argparse
import glob
import json
import math
import os
import sys

from mcap_ros2.reader import read_ros2_messages

BACK, CONNECT, FRONT = (255, 0, 0), (255, 230, 0), (0, 80, 255)


def fail(msg):
    print(f"check_bag_output: {msg}", file=sys.stderr)
    sys.exit(1)


def stamp_ns(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--frames", type=int, default=None, help="expected number of frames")
    a = ap.parse_args()

    expected = {}
    for p in glob.glob(os.path.join(a.out, "*.json")):
        with open(p) as f:
            j = json.load(f)
        if isinstance(j, dict) and "stamp_ns" in j:
            expected[j["stamp_ns"]] = j
    dets, markers = {}, {}
    for m in read_ros2_messages(os.path.join(a.out, "detections.mcap")):
        t = m.channel.topic
        if m.schema.name not in ("vision_msgs/msg/Detection3DArray", "visualization_msgs/msg/MarkerArray"):
            fail(f"unexpected schema {m.schema.name} on {t}")
        if m.schema.encoding != "ros2msg" or m.channel.message_encoding != "cdr":
            fail(f"{t}: encoding {m.schema.encoding}/{m.channel.message_encoding}")
        if t == "/citrus_loc/detections":
            s = stamp_ns(m.ros_msg.header)
            if m.log_time_ns != s:
                fail(f"{t}: log time {m.log_time_ns} != header stamp {s}")
            dets[s] = m.ros_msg
        elif t == "/citrus_loc/markers":
            ms = m.ros_msg.markers
            markers[stamp_ns(ms[0].header)] = ms
        else:
            fail(f"unexpected topic {t}")
    if set(dets) != set(expected) or set(markers) != set(expected):
        fail(f"stamps: detections {sorted(dets)}, markers {sorted(markers)}, frame JSON {sorted(expected)}")
    if a.frames is not None and len(dets) != a.frames:
        fail(f"{len(dets)} frames, expected {a.frames}")

    n_det, err_c, err_s = 0, 0.0, 0.0
    for s, j in sorted(expected.items()):
        msg = dets[s]
        if msg.header.frame_id != j["frame_id"]:
            fail(f"{s}: frame_id {msg.header.frame_id!r} != {j['frame_id']!r}")
        located = [f for f in j["fruits"] if f["location"]["centre_mm"] is not None
                   and None not in (f["location"]["dx_mm"], f["location"]["dy_mm"], f["location"]["dz_mm"])]
        if len(msg.detections) != len(located):
            fail(f"{s}: {len(msg.detections)} detections, {len(located)} located fruit in the JSON")
        for d, f in zip(msg.detections, located):
            l = f["location"]
            c = d.bbox.center.position
            q = d.bbox.center.orientation
            want_c = [v / 1000 for v in l["centre_mm"]]
            want_s = [l["dx_mm"] / 1000, l["dy_mm"] / 1000, l["dz_mm"] / 1000]
            ec = max(abs(x - y) for x, y in zip([c.x, c.y, c.z], want_c))
            es = max(abs(x - y) for x, y in zip([d.bbox.size.x, d.bbox.size.y, d.bbox.size.z], want_s))
            if ec > 1e-9 or es > 1e-9 or (q.x, q.y, q.z, q.w) != (0, 0, 0, 1):
                fail(f"{s} fruit {f['index']}: centre {c} size {d.bbox.size} vs {want_c} {want_s}")
            h = d.results[0].hypothesis
            if h.class_id != (f["class_name"] or "citrus") or abs(h.score - f["score"]) > 1e-6:
                fail(f"{s} fruit {f['index']}: hypothesis {h.class_id} {h.score} vs {f['class_name']} {f['score']}")
            if d.id != str(f["index"]) or d.header.frame_id != j["frame_id"]:
                fail(f"{s} fruit {f['index']}: id {d.id!r}, frame {d.header.frame_id!r}")
            err_c, err_s, n_det = max(err_c, ec), max(err_s, es), n_det + 1
        ms = markers[s]
        if ms[0].action != 3:
            fail(f"{s}: first marker is not DELETEALL")
        boxes = [m for m in ms if m.type == 5 and m.action == 0]
        texts = [m for m in ms if m.type == 9 and m.action == 0]
        if len(texts) != len(located) or len(boxes) != sum(f["location"]["corners_mm"] is not None for f in located):
            fail(f"{s}: {len(boxes)} boxes and {len(texts)} labels for {len(located)} fruit")
        for b in boxes:
            f = next(f for f in located if f["index"] == b.id)
            corners = [[v / 1000 for v in p] for p in f["location"]["corners_mm"]]
            if len(b.points) != 24 or len(b.colors) != 24:
                fail(f"{s}: box {b.id} has {len(b.points)} points, {len(b.colors)} colours")
            got = {tuple(round(v, 9) for v in (p.x, p.y, p.z)) for p in b.points}
            want = {tuple(round(v, 9) for v in p) for p in corners}
            if got != want:
                fail(f"{s}: box {b.id} points are not the fruit's corners")
            cols = [tuple(round(c * 255) for c in (k.r, k.g, k.b)) for k in b.colors]
            if cols[:8] != [BACK] * 8 or cols[8:16] != [CONNECT] * 8 or cols[16:] != [FRONT] * 8:
                fail(f"{s}: box {b.id} colours {cols}")
        for t in texts:
            f = next(f for f in located if f["index"] == t.id)
            l = f["location"]
            if t.text != f"{l['dx_mm']:.0f} x {l['dy_mm']:.0f} x {l['dz_mm']:.0f} mm":
                fail(f"{s}: label {t.text!r}")
    print(json.dumps({"frames": len(dets), "detections": n_det, "max_centre_err_m": err_c,
                      "max_size_err_m": err_s}))


if __name__ == "__main__":
    main()
