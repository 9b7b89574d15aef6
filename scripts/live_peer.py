#!/usr/bin/env python3
"""The other end of `citrus-loc node` in the tests: a camera and a listener on Eclipse Cyclone DDS
(`pip install cyclonedds`), an implementation independent of the node's RustDDS.

It publishes the messages a plan (JSON, written by tests/ros2_live.rs) lists, in order, on the
ROS 2 DDS topics (`rt/<topic>`, type names `pkg::msg::dds_::Name_`, XCDR1 as rmw_cyclonedds uses),
and listens to the node's detections, markers and status. A message with `"await": true` is re-sent
every `resend_s` until the node answers its stamp (the first one may be lost while discovery
settles). It prints one JSON object on stdout: the answers by stamp, the last status, timings.

Loopback only: the Cyclone configuration is set in CYCLONEDDS_URI by the caller (see the test).
"""

import argparse
import json
import sys
import time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
from cyclonedds.idl import _machinery


def _fast_octets():
    """Cyclone's Python binding writes a sequence<uint8> through struct.pack of every element and
    reads it back as a list (about 1 s for a 1920x1080 image); the bytes are the same when copied at
    once, as its own `bytes` type does."""
    seq = _machinery.PlainCdrV2SequenceOfPrimitiveMachine
    plain_ser, plain_de = seq.serialize, seq.deserialize

    def serialize(self, buffer, value, *a, **k):
        if self.code != "B":
            return plain_ser(self, buffer, value, *a, **k)
        assert self.max_length is None or len(value) <= self.max_length
        buffer.align(4)
        buffer.write("I", 4, len(value))
        buffer.write_bytes(bytes(value))

    def deserialize(self, buffer, *a, **k):
        if self.code != "B":
            return plain_de(self, buffer, *a, **k)
        buffer.align(4)
        return buffer.read_bytes(buffer.read("I", 4))

    seq.serialize, seq.deserialize = serialize, deserialize


_fast_octets()


def ros(pkg, name):
    return f"{pkg}::msg::dds_::{name}_"


@dataclass
class Time(IdlStruct, typename=ros("builtin_interfaces", "Time")):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename=ros("std_msgs", "Header")):
    stamp: Time
    frame_id: str


@dataclass
class Image(IdlStruct, typename=ros("sensor_msgs", "Image")):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
class CompressedImage(IdlStruct, typename=ros("sensor_msgs", "CompressedImage")):
    header: Header
    format: str
    data: sequence[uint8]


@dataclass
class RegionOfInterest(IdlStruct, typename=ros("sensor_msgs", "RegionOfInterest")):
    x_offset: uint32
    y_offset: uint32
    height: uint32
    width: uint32
    do_rectify: bool


@dataclass
class CameraInfo(IdlStruct, typename=ros("sensor_msgs", "CameraInfo")):
    header: Header
    height: uint32
    width: uint32
    distortion_model: str
    d: sequence[float64]
    k: array[float64, 9]
    r: array[float64, 9]
    p: array[float64, 12]
    binning_x: uint32
    binning_y: uint32
    roi: RegionOfInterest


@dataclass
class Point(IdlStruct, typename=ros("geometry_msgs", "Point")):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename=ros("geometry_msgs", "Quaternion")):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Vector3(IdlStruct, typename=ros("geometry_msgs", "Vector3")):
    x: float64
    y: float64
    z: float64


@dataclass
class Pose(IdlStruct, typename=ros("geometry_msgs", "Pose")):
    position: Point
    orientation: Quaternion


@dataclass
class PoseWithCovariance(IdlStruct, typename=ros("geometry_msgs", "PoseWithCovariance")):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
class ObjectHypothesis(IdlStruct, typename=ros("vision_msgs", "ObjectHypothesis")):
    class_id: str
    score: float64


@dataclass
class ObjectHypothesisWithPose(IdlStruct, typename=ros("vision_msgs", "ObjectHypothesisWithPose")):
    hypothesis: ObjectHypothesis
    pose: PoseWithCovariance


@dataclass
class BoundingBox3D(IdlStruct, typename=ros("vision_msgs", "BoundingBox3D")):
    center: Pose
    size: Vector3


@dataclass
class Detection3D(IdlStruct, typename=ros("vision_msgs", "Detection3D")):
    header: Header
    results: sequence[ObjectHypothesisWithPose]
    bbox: BoundingBox3D
    id: str


@dataclass
class Detection3DArray(IdlStruct, typename=ros("vision_msgs", "Detection3DArray")):
    header: Header
    detections: sequence[Detection3D]


@dataclass
class Point2D(IdlStruct, typename=ros("vision_msgs", "Point2D")):
    x: float64
    y: float64


@dataclass
class Pose2D(IdlStruct, typename=ros("vision_msgs", "Pose2D")):
    position: Point2D
    theta: float64


@dataclass
class BoundingBox2D(IdlStruct, typename=ros("vision_msgs", "BoundingBox2D")):
    center: Pose2D
    size_x: float64
    size_y: float64


@dataclass
class Detection2D(IdlStruct, typename=ros("vision_msgs", "Detection2D")):
    header: Header
    results: sequence[ObjectHypothesisWithPose]
    bbox: BoundingBox2D
    id: str


@dataclass
class Detection2DArray(IdlStruct, typename=ros("vision_msgs", "Detection2DArray")):
    header: Header
    detections: sequence[Detection2D]


@dataclass
class ColorRGBA(IdlStruct, typename=ros("std_msgs", "ColorRGBA")):
    r: float32
    g: float32
    b: float32
    a: float32


@dataclass
class Duration(IdlStruct, typename=ros("builtin_interfaces", "Duration")):
    sec: int32
    nanosec: uint32


@dataclass
class UVCoordinate(IdlStruct, typename=ros("visualization_msgs", "UVCoordinate")):
    u: float32
    v: float32


@dataclass
class MeshFile(IdlStruct, typename=ros("visualization_msgs", "MeshFile")):
    filename: str
    data: sequence[uint8]


@dataclass
class Marker(IdlStruct, typename=ros("visualization_msgs", "Marker")):
    header: Header
    ns: str
    id: int32
    type: int32
    action: int32
    pose: Pose
    scale: Vector3
    color: ColorRGBA
    lifetime: Duration
    frame_locked: bool
    points: sequence[Point]
    colors: sequence[ColorRGBA]
    texture_resource: str
    texture: CompressedImage
    uv_coordinates: sequence[UVCoordinate]
    text: str
    mesh_resource: str
    mesh_file: MeshFile
    mesh_use_embedded_materials: bool


@dataclass
class MarkerArray(IdlStruct, typename=ros("visualization_msgs", "MarkerArray")):
    markers: sequence[Marker]


@dataclass
class KeyValue(IdlStruct, typename=ros("diagnostic_msgs", "KeyValue")):
    key: str
    value: str


@dataclass
class DiagnosticStatus(IdlStruct, typename=ros("diagnostic_msgs", "DiagnosticStatus")):
    level: uint8
    name: str
    message: str
    hardware_id: str
    values: sequence[KeyValue]


@dataclass
class DiagnosticArray(IdlStruct, typename=ros("diagnostic_msgs", "DiagnosticArray")):
    header: Header
    status: sequence[DiagnosticStatus]


def stamp_ns(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def header(stamp, frame_id):
    return Header(Time(stamp // 1_000_000_000, stamp % 1_000_000_000), frame_id)


def read(path):
    with open(path, "rb") as f:
        return f.read()


def build(m):
    """The message a plan entry describes."""
    h = header(m["stamp_ns"], m.get("frame_id", "camera_optical"))
    kind = m["kind"]
    if kind == "image":
        data = read(m["data"])[: m.get("cut", None)]
        return Image(h, m["height"], m["width"], m["encoding"], 0, m["step"], data)
    if kind == "compressed":
        return CompressedImage(h, m["format"], read(m["data"])[: m.get("cut", None)])
    if kind == "info":
        k = m["k"]
        p = [k[0], k[1], k[2], 0.0, k[3], k[4], k[5], 0.0, k[6], k[7], k[8], 0.0]
        r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        roi = RegionOfInterest(0, 0, 0, 0, False)
        return CameraInfo(h, m["height"], m["width"], "plumb_bob", [0.0] * 5, k, r, p, 0, 0, roi)
    raise ValueError(f"unknown kind {kind}")


def qos_of(reliable, depth=4):
    rel = Policy.Reliability.Reliable(duration(seconds=1)) if reliable else Policy.Reliability.BestEffort
    return Qos(rel, Policy.History.KeepLast(depth), Policy.DataRepresentation(use_cdrv0_representation=True))


class Peer:
    def __init__(self, plan):
        self.plan = plan
        self.dp = DomainParticipant(plan["domain"])
        self.answers = {}
        self.markers = {}
        self.boxes2d = {}
        self.status = None
        self.writers = {}
        reliable = plan.get("camera_reliable", False)
        for role, (topic, typ) in plan["inputs"].items():
            t = Topic(self.dp, "rt" + topic, globals()[typ])
            self.writers[role] = DataWriter(self.dp, t, qos=qos_of(reliable))
        out_qos = qos_of(True, 16)
        self.readers = {}
        for role, (topic, typ) in plan["outputs"].items():
            t = Topic(self.dp, "rt" + topic, globals()[typ])
            self.readers[role] = DataReader(self.dp, t, qos=out_qos)

    def poll(self):
        for role, r in self.readers.items():
            for s in r.take(N=64):
                if role == "detections":
                    self.answers[stamp_ns(s.header)] = {
                        "frame_id": s.header.frame_id,
                        "received": time.monotonic(),
                        "detections": [
                            {
                                "id": d.id,
                                "class_id": d.results[0].hypothesis.class_id if d.results else None,
                                "score": d.results[0].hypothesis.score if d.results else None,
                                "stamp_ns": stamp_ns(d.header),
                                "centre_m": [d.bbox.center.position.x, d.bbox.center.position.y,
                                             d.bbox.center.position.z],
                                "size_m": [d.bbox.size.x, d.bbox.size.y, d.bbox.size.z],
                            }
                            for d in s.detections
                        ],
                    }
                elif role == "markers":
                    ms = s.markers
                    self.markers[stamp_ns(ms[0].header) if ms else 0] = {
                        "count": len(ms),
                        "frame_ids": sorted({m.header.frame_id for m in ms}),
                        "boxes": len([m for m in ms if m.type == 5 and m.action == 0]),
                        "texts": [m.text for m in ms if m.type == 9],
                    }
                elif role == "boxes2d":
                    self.boxes2d[stamp_ns(s.header)] = len(s.detections)
                elif role == "status":
                    st = s.status[0]
                    self.status = {"name": st.name, "message": st.message,
                                   "values": {kv.key: kv.value for kv in st.values}}

    def wait_matched(self, timeout_s):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if all(w.get_matched_subscriptions() for w in self.writers.values()) and all(
                r.get_matched_publications() for r in self.readers.values()
            ):
                return True
            time.sleep(0.05)
        return False

    def wait_answer(self, stamp, timeout_s):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.poll()
            if stamp in self.answers:
                return True
            time.sleep(0.002)
        return False

    def run(self):
        out = {"matched": self.wait_matched(self.plan.get("match_timeout_s", 20)), "sent": [], "timeouts": []}
        resend_s = self.plan.get("resend_s", 1.0)
        group = []
        for m in self.plan["messages"]:
            group.append((m, build(m)))
            if not m.get("await") and not m.get("pause_s"):
                continue
            for _ in range(self.plan.get("tries", 10)):
                t0 = time.monotonic()
                for gm, msg in group:
                    self.writers[gm["role"]].write(msg)
                    if gm["role"] == "info":
                        # Before the images, as a driver sends it: a frame takes the info at or before it.
                        time.sleep(0.05)
                out["sent"].append({"stamp_ns": m["stamp_ns"], "sent": t0})
                if not m.get("await"):
                    time.sleep(m["pause_s"])
                    break
                if self.wait_answer(m["stamp_ns"], resend_s):
                    break
            else:
                out["timeouts"].append(m["stamp_ns"])
            group = []
        for gm, msg in group:
            self.writers[gm["role"]].write(msg)
        end = time.monotonic() + self.plan.get("linger_s", 0.5)
        while time.monotonic() < end:
            self.poll()
            time.sleep(0.01)
        # The node's status comes every few seconds: wait for one if none came yet.
        end = time.monotonic() + self.plan.get("status_timeout_s", 0)
        while self.status is None and time.monotonic() < end:
            self.poll()
            time.sleep(0.05)
        out["answers"] = {str(k): v for k, v in self.answers.items()}
        out["markers"] = {str(k): v for k, v in self.markers.items()}
        out["boxes2d"] = {str(k): v for k, v in self.boxes2d.items()}
        out["status"] = self.status
        return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("plan", help="JSON plan written by the test")
    a = ap.parse_args()
    with open(a.plan) as f:
        plan = json.load(f)
    out = Peer(plan).run()
    json.dump(out, sys.stdout)
    sys.stdout.write("\n")


if __name__ == "__main__":
    main()
