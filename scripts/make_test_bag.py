#!/usr/bin/env python3
"""Packs RGB-D frames (a folder as `citrus_loc::synth::Scene::write_to_dir` writes it: rgb/<stem>.png,
depth/<stem>.png in u16 mm, camera.json) into a ROS 2 bag in MCAP, with the `mcap` and
`mcap-ros2-support` packages: sensor_msgs/msg/Image (or CompressedImage) colour, Image depth
(16UC1 mm or 32FC1 m) and CameraInfo, CDR-encoded, schemas embedded as ros2msg.

Frame i is stamped T0 + i * 100 ms (colour, info); its depth T0 + i * 100 ms + offset. Options make
the cases the tests need: padded rows (step > width * bytes), a depth stamp off by a few ms, dropped
depth messages, and bad messages (unknown encoding, step too small, CDR cut short), or a truncated
file. Prints a JSON manifest: per frame its source stem, stamp_ns and what was done to it.

    python3 scripts/make_test_bag.py --frames DIR --out rec.mcap --colour bgr8 --depth 32FC1 \
        --compression lz4 --depth-offset-ms 1=4 --drop-depth 2
"""

import argparse
import json
import os
import sys

import cv2
import numpy as np
from mcap.writer import CompressionType, Writer
from mcap_ros2._dynamic import serialize_dynamic

T0_NS = 1_700_000_000_000_000_000
PERIOD_NS = 100_000_000
FRAME_ID = "zed_left_camera_optical_frame"
SEP = "=" * 80 + "\n"

HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
TIME = "int32 sec\nuint32 nanosec\n"


def concat(main, deps):
    return main + "".join(f"{SEP}MSG: {name}\n{text}" for name, text in deps)


IMAGE_SCHEMA = concat(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\n"
    "uint32 step\nuint8[] data\n",
    [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)],
)
COMPRESSED_SCHEMA = concat(
    "std_msgs/Header header\nstring format\nuint8[] data\n",
    [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)],
)
INFO_SCHEMA = concat(
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n"
    "float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n"
    "RegionOfInterest roi\n",
    [
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
        (
            "sensor_msgs/RegionOfInterest",
            "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n",
        ),
    ],
)


def header(stamp_ns):
    return {
        "stamp": {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000},
        "frame_id": FRAME_ID,
    }


def pairs(spec):
    """'1=4,3=-2' -> {1: 4.0, 3: -2.0}"""
    out = {}
    for item in filter(None, (spec or "").split(",")):
        k, v = item.split("=")
        out[int(k)] = float(v)
    return out


def padded(rows, pad):
    """rows: (h, row_bytes) uint8 -> bytes with `pad` extra bytes per row, and the step."""
    h, n = rows.shape
    if pad:
        rows = np.concatenate([rows, np.full((h, pad), 0xEE, np.uint8)], axis=1)
    return rows.tobytes(), n + pad


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", required=True, help="folder with rgb/, depth/ and camera.json")
    ap.add_argument("--out", required=True)
    ap.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    ap.add_argument("--colour", choices=["rgb8", "bgr8", "rgba8", "bgra8", "png", "jpeg"], default="rgb8")
    ap.add_argument("--depth", choices=["16UC1", "32FC1"], default="16UC1")
    ap.add_argument("--depth-32f-mm", action="store_true",
                    help="32FC1 depth holding millimetres instead of metres (a wrong driver)")
    ap.add_argument("--pad", type=int, default=0, help="extra bytes at the end of every image row")
    ap.add_argument("--depth-offset-ms", default="", help="frame=ms,...: depth stamp offsets")
    ap.add_argument("--drop-depth", default="", help="frame,...: frames without a depth message")
    ap.add_argument("--bad-encoding", default="", help="frame,...: colour encoding 'yuv422'")
    ap.add_argument("--bad-step", default="", help="frame,...: colour step one byte short of a row")
    ap.add_argument("--cut-cdr", default="", help="frame,...: colour message cut to half its bytes")
    ap.add_argument("--cut-jpeg", default="", help="frame,...: compressed colour data cut to half its bytes")
    ap.add_argument("--corrupt-jpeg", default="", help="frame,...: compressed colour entropy data overwritten")
    ap.add_argument("--dup-stamp", default="", help="frame,...: a second colour message with the frame's stamp")
    ap.add_argument("--neg-stamp", default="", help="frame,...: colour header.stamp.sec negative (-5)")
    ap.add_argument("--truncate", type=float, default=None, help="keep this share of the file's bytes")
    ap.add_argument("--rgb-topic", default="/zed2/zed_node/rgb/image_rect_color")
    ap.add_argument("--depth-topic", default="/zed2/zed_node/depth/depth_registered")
    ap.add_argument("--info-topic", default="/zed2/zed_node/rgb/camera_info")
    a = ap.parse_args()

    ints = lambda s: {int(x) for x in s.split(",") if x}
    offsets = pairs(a.depth_offset_ms)
    drop, bad_enc, bad_step, cut = ints(a.drop_depth), ints(a.bad_encoding), ints(a.bad_step), ints(a.cut_cdr)
    cut_jpeg, corrupt_jpeg, dup, neg = ints(a.cut_jpeg), ints(a.corrupt_jpeg), ints(a.dup_stamp), ints(a.neg_stamp)
    with open(os.path.join(a.frames, "camera.json")) as f:
        cam = json.load(f)
    stems = sorted(os.path.splitext(n)[0] for n in os.listdir(os.path.join(a.frames, "rgb")) if n.endswith(".png"))
    if not stems:
        sys.exit(f"{a.frames}/rgb holds no PNG")

    compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    raw_colour = a.colour not in ("png", "jpeg")
    colour_schema = ("sensor_msgs/msg/Image", IMAGE_SCHEMA) if raw_colour else (
        "sensor_msgs/msg/CompressedImage", COMPRESSED_SCHEMA)
    enc = {}
    out = open(a.out, "wb")
    w = Writer(out, compression=compression[a.compression], chunk_size=256 * 1024)
    w.start(profile="ros2", library="citrus-loc make_test_bag.py")
    channels = {}
    for topic, (name, text) in [
        (a.rgb_topic, colour_schema),
        (a.depth_topic, ("sensor_msgs/msg/Image", IMAGE_SCHEMA)),
        (a.info_topic, ("sensor_msgs/msg/CameraInfo", INFO_SCHEMA)),
    ]:
        sid = w.register_schema(name=name, encoding="ros2msg", data=text.encode())
        channels[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
        enc[topic] = serialize_dynamic(name, text)[name]

    seq = 0

    def put(topic, stamp, msg, cut_half=False):
        nonlocal seq
        data = enc[topic](msg)
        if cut_half:
            data = data[: len(data) // 2]
        w.add_message(channel_id=channels[topic], log_time=stamp, publish_time=stamp, sequence=seq, data=data)
        seq += 1

    manifest = []
    for i, stem in enumerate(stems):
        bgr = cv2.imread(os.path.join(a.frames, "rgb", stem + ".png"), cv2.IMREAD_COLOR)
        depth = cv2.imread(os.path.join(a.frames, "depth", stem + ".png"), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16, "depth PNG must be u16 mm"
        h, wd = depth.shape
        stamp = T0_NS + i * PERIOD_NS
        d_stamp = stamp + int(round(offsets.get(i, 0.0) * 1e6))
        k = [cam["fx_px"], 0.0, cam["cx_px"], 0.0, cam["fy_px"], cam["cy_px"], 0.0, 0.0, 1.0]
        p = [cam["fx_px"], 0.0, cam["cx_px"], 0.0, 0.0, cam["fy_px"], cam["cy_px"], 0.0, 0.0, 0.0, 1.0, 0.0]
        # Info first, as a driver publishes it with (just before) the image.
        put(a.info_topic, stamp, {
            "header": header(stamp), "height": h, "width": wd, "distortion_model": "plumb_bob",
            "d": [0.0] * 5, "k": k, "r": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], "p": p,
            "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        })
        if raw_colour:
            pix = {
                "rgb8": lambda: cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB),
                "bgr8": lambda: bgr,
                "rgba8": lambda: cv2.cvtColor(bgr, cv2.COLOR_BGR2RGBA),
                "bgra8": lambda: cv2.cvtColor(bgr, cv2.COLOR_BGR2BGRA),
            }[a.colour]()
            data, step = padded(np.ascontiguousarray(pix).reshape(h, -1), a.pad)
            encoding = "yuv422" if i in bad_enc else a.colour
            if i in bad_step:
                step = wd * pix.shape[2] - 1
            put(a.rgb_topic, stamp, {"header": header(stamp), "height": h, "width": wd, "encoding": encoding,
                                     "is_bigendian": 0, "step": step, "data": data}, cut_half=i in cut)
        else:
            ok, buf = cv2.imencode("." + ("jpg" if a.colour == "jpeg" else "png"), bgr)
            assert ok
            data = buf.tobytes()
            if i in cut_jpeg:
                data = data[: len(data) // 2]
            if i in corrupt_jpeg:
                # Past the headers, in the entropy-coded data: bytes that are no valid Huffman code.
                mid = len(data) // 2
                data = data[:mid] + b"\xff\x00" * 64 + b"\xff\xd0" + bytes(range(256)) * 4 + data[mid + 1700:]
            h = header(stamp)
            if i in neg:
                h["stamp"]["sec"] = -5
            put(a.rgb_topic, stamp, {"header": h, "format": a.colour, "data": data}, cut_half=i in cut)
            if i in dup:
                put(a.rgb_topic, stamp, {"header": header(stamp), "format": a.colour, "data": buf.tobytes()})
        if i not in drop:
            if a.depth == "16UC1":
                rows = depth.astype("<u2").view(np.uint8).reshape(h, -1)
            else:
                m = depth.astype(np.float32) / np.float32(1.0 if a.depth_32f_mm else 1000.0)
                # Missing depth as the wrappers publish it: NaN, and some +inf and 0.
                m[depth == 0] = np.nan
                miss = np.flatnonzero(depth.reshape(-1) == 0)
                m.reshape(-1)[miss[1::3]] = np.inf
                m.reshape(-1)[miss[2::3]] = 0.0
                rows = m.astype("<f4").view(np.uint8).reshape(h, -1)
            data, step = padded(rows, a.pad)
            put(a.depth_topic, d_stamp, {"header": header(d_stamp), "height": h, "width": wd, "encoding": a.depth,
                                         "is_bigendian": 0, "step": step, "data": data})
        manifest.append({"index": i, "stem": stem, "stamp_ns": stamp, "depth_dropped": i in drop,
                         "bad": i in bad_enc or i in bad_step or i in cut or i in cut_jpeg or i in corrupt_jpeg
                         or i in neg})
    w.finish()
    out.close()
    if a.truncate is not None:
        size = os.path.getsize(a.out)
        with open(a.out, "r+b") as f:
            f.truncate(int(size * a.truncate))
    json.dump({"bag": a.out, "frames": manifest}, sys.stdout)
    print()


if __name__ == "__main__":
    main()
