#!/usr/bin/env python3
"""Survey-scale citrus-loc on Ray Data: one frame JSON per frame and a Parquet table of all fruit.

    python ray_survey.py --rgb survey/rgb --depth survey/depth --camera survey/camera.json --out results
    python ray_survey.py --pairs pairs.csv --camera camera.json --out s3://bucket/results   # URIs

Frames come from two folders matched by file stem (as ``citrus-loc run``), or from a CSV of
``rgb,depth`` URIs (any filesystem pyarrow reads: local, s3://, gs://, hdfs://). ``map_batches``
runs a ``CitrusLocator`` actor pool, one ``citrus_loc.Pipeline`` per actor (its GPU pipelines and
ONNX session live as long as the actor); actors ask for a GPU when the cluster has one.

Outputs under ``--out``: ``frames/<stem>.json`` (the frame JSON of ``citrus-loc run``, written
atomically, so a rerun skips frames already done unless ``--force``), ``fruit/`` (a Parquet table,
one row per fruit) and ``failed.json`` (frames that could not be processed, with the reason).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

import citrus_loc as cl

IMAGE_EXT = {".png", ".jpg", ".jpeg", ".tif", ".tiff"}
DEPTH_EXT = {".png", ".tif", ".tiff", ".npy"}

# Columns of the fruit table (mm, px); None/NaN where a fruit had no usable depth.
FRUIT_COLUMNS = [
    "frame", "fruit", "score", "class_name", "box_x", "box_y", "box_w", "box_h", "otsu_t", "region_px", "hull_px",
    "valid_share", "dx_mm", "dy_mm", "dz_mm", "distance_mm", "centre_x_mm", "centre_y_mm", "centre_z_mm",
    "q0_x_mm", "q0_y_mm", "q0_z_mm", "flags",
]


def list_pairs(rgb: str, depth: str) -> List[Tuple[str, str, str]]:
    """(stem, rgb path, depth path) of two folders matched by file stem, sorted, as ``citrus-loc run``."""
    rgbs = sorted(p for p in Path(rgb).iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXT)
    depths = sorted(p for p in Path(depth).iterdir() if p.is_file() and p.suffix.lower() in DEPTH_EXT)
    out = []
    for r in rgbs:
        d = next((d for d in depths if d.stem == r.stem and d != r), None)
        d = d or next((d for d in depths if d.stem.startswith(r.stem) and d != r), None)
        if d is None:
            print(f"ray_survey: {r}: no depth file with stem {r.stem} in {depth}: skipped")
            continue
        out.append((r.stem, str(r), str(d)))
    if not out:
        raise SystemExit(f"ray_survey: no RGB/depth pairs in {rgb} and {depth}")
    return out


def read_pairs_csv(path: str) -> List[Tuple[str, str, str]]:
    """(stem, rgb URI, depth URI) from a CSV with columns rgb,depth (a header row is optional)."""
    out = []
    with open(path, newline="") as f:
        for row in csv.reader(f):
            if not row or row[0].strip().lower() == "rgb":
                continue
            if len(row) < 2:
                raise SystemExit(f"ray_survey: {path}: expected 'rgb,depth' per line, got {row}")
            r, d = row[0].strip(), row[1].strip()
            out.append((Path(r.split("?")[0]).stem, r, d))
    return out


def _local(uri: str, tmp: str) -> str:
    """A local path for ``uri``: itself for local files, else a copy fetched with pyarrow.fs."""
    if "://" not in uri or uri.startswith("file://"):
        return uri[len("file://"):] if uri.startswith("file://") else uri
    from pyarrow import fs

    filesystem, path = fs.FileSystem.from_uri(uri)
    dst = os.path.join(tmp, Path(path).name)
    with filesystem.open_input_stream(path) as src, open(dst, "wb") as out:
        out.write(src.read())
    return dst


def _write_text(out: str, rel: str, text: str) -> None:
    """Writes ``out/rel`` atomically (a temporary file, then a rename), locally or through pyarrow.fs."""
    if "://" in out and not out.startswith("file://"):
        from pyarrow import fs

        filesystem, base = fs.FileSystem.from_uri(out)
        with filesystem.open_output_stream(f"{base}/{rel}") as f:
            f.write(text.encode())
        return
    path = Path(out.removeprefix("file://")) / rel
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    tmp.write_text(text)
    os.replace(tmp, path)


def _read_text(out: str, rel: str) -> str:
    if "://" in out and not out.startswith("file://"):
        from pyarrow import fs

        filesystem, base = fs.FileSystem.from_uri(out)
        with filesystem.open_input_stream(f"{base}/{rel}") as f:
            return f.read().decode()
    return (Path(out.removeprefix("file://")) / rel).read_text()


def _exists(out: str, rel: str) -> bool:
    if "://" in out and not out.startswith("file://"):
        from pyarrow import fs

        filesystem, base = fs.FileSystem.from_uri(out)
        return filesystem.get_file_info(f"{base}/{rel}").type != fs.FileType.NotFound
    return (Path(out.removeprefix("file://")) / rel).exists()


def fruit_rows(stem: str, record: Dict[str, Any]) -> List[Dict[str, Any]]:
    """The fruit table's rows of one frame JSON."""
    rows = []
    for f in record["fruits"]:
        loc = f["location"]
        c = loc.get("centre_mm") or [None] * 3
        q = loc.get("q0_mm") or [None] * 3
        b = f["bbox"]
        rows.append({
            "frame": stem, "fruit": f["index"], "score": f["score"], "class_name": f.get("class_name"),
            "box_x": b["x"], "box_y": b["y"], "box_w": b["w"], "box_h": b["h"], "otsu_t": f["otsu_t"],
            "region_px": f["region_area_px"], "hull_px": f["hull_area_px"],
            "valid_share": f["restore"]["valid_share_before"], "dx_mm": loc.get("dx_mm"), "dy_mm": loc.get("dy_mm"),
            "dz_mm": loc.get("dz_mm"), "distance_mm": loc.get("distance_mm"),
            "centre_x_mm": c[0], "centre_y_mm": c[1], "centre_z_mm": c[2],
            "q0_x_mm": q[0], "q0_y_mm": q[1], "q0_z_mm": q[2],
            "flags": ";".join(str(x) for x in loc.get("flags", [])),
        })
    return rows


class CitrusLocator:
    """A Ray Data callable class: one ``citrus_loc.Pipeline`` per actor, frames in, fruit rows out.

    Each batch (columns ``stem``, ``rgb``, ``depth``) goes through ``Pipeline.run_batch`` at once;
    each frame's JSON is written to ``out/frames/<stem>.json``. A frame that fails is reported in
    the ``error`` column (one row, no fruit) and the others go on.
    """

    def __init__(self, camera: str, out: str, force: bool = False, **pipeline_kwargs: Any) -> None:
        self.camera_path = camera
        self.out = out
        self.force = force
        self.pipe = cl.Pipeline(**pipeline_kwargs)
        self.cameras: Dict[Tuple[int, int], cl.Camera] = {}

    def _camera(self, w: int, h: int) -> cl.Camera:
        if (w, h) not in self.cameras:
            with tempfile.TemporaryDirectory() as tmp:
                self.cameras[(w, h)] = cl.Camera.load(_local(self.camera_path, tmp), w, h)
        return self.cameras[(w, h)]

    def __call__(self, batch: Dict[str, np.ndarray]) -> Dict[str, List[Any]]:
        rows: List[Dict[str, Any]] = []
        frames, stems = [], []
        with tempfile.TemporaryDirectory() as tmp:
            for stem, rgb_uri, depth_uri in zip(batch["stem"], batch["rgb"], batch["depth"]):
                stem = str(stem)
                rel = f"frames/{stem}.json"
                try:
                    if not self.force and _exists(self.out, rel):
                        done = json.loads(_read_text(self.out, rel))
                        rows += [dict(r, error=None, status="skipped") for r in fruit_rows(stem, done)]
                        continue
                    rgb = cl.load_rgb(_local(str(rgb_uri), tmp))
                    depth = cl.read_depth(_local(str(depth_uri), tmp))
                    cam = self._camera(rgb.shape[1], rgb.shape[0])
                    frames.append((rgb, depth, cam))
                    stems.append(stem)
                except Exception as e:  # a bad frame is reported and skipped
                    rows.append(dict({k: None for k in FRUIT_COLUMNS}, frame=stem, error=str(e), status="failed"))
            results: List[Any] = []
            try:
                results = self.pipe.run_batch(frames) if frames else []
            except (ValueError, RuntimeError):
                # One bad frame fails the batch: run frame by frame to keep the others.
                results = []
                for fr, stem in zip(frames, stems):
                    try:
                        results.append(self.pipe.run(*fr))
                    except (ValueError, RuntimeError) as e:
                        results.append(e)
            for stem, res in zip(stems, results):
                if isinstance(res, Exception):
                    rows.append(dict({k: None for k in FRUIT_COLUMNS}, frame=stem, error=str(res), status="failed"))
                    continue
                _write_text(self.out, f"frames/{stem}.json", res.to_json())
                rows += [dict(r, error=None, status="processed") for r in fruit_rows(stem, res.to_dict())]
        cols = FRUIT_COLUMNS + ["error", "status"]
        return {k: [r.get(k) for r in rows] for k in cols}


def run_survey(
    pairs: List[Tuple[str, str, str]],
    camera: str,
    out: str,
    actors: int = 1,
    batch_size: int = 2,
    force: bool = False,
    num_gpus: Optional[float] = None,
    num_cpus: float = 1.0,
    **pipeline_kwargs: Any,
) -> Dict[str, Any]:
    """Runs the survey on the current Ray cluster (``ray.init`` first); returns a summary.

    Each actor reserves ``num_cpus`` CPUs and, where the cluster has GPUs, ``num_gpus`` (default 1).
    """
    import pandas as pd
    import ray

    if num_gpus is None:
        num_gpus = 1.0 if ray.cluster_resources().get("GPU", 0) > 0 else 0.0
    if not pairs:
        raise ValueError("no frames")
    t0 = time.perf_counter()
    # Blocks straight from the driver: no upstream tasks competing with the actors for CPUs.
    items = [{"stem": s, "rgb": r, "depth": d} for s, r, d in pairs]
    ds = ray.data.from_items(items, override_num_blocks=max(1, min(len(pairs), actors * 4)))
    rows = ds.map_batches(
        CitrusLocator,
        fn_constructor_kwargs=dict(camera=camera, out=out, force=force, **pipeline_kwargs),
        batch_size=batch_size,
        batch_format="numpy",
        concurrency=actors,
        num_gpus=num_gpus,
        num_cpus=num_cpus,
    )
    table: pd.DataFrame = rows.to_pandas()
    seconds = time.perf_counter() - t0
    failed = table[table["status"] == "failed"][["frame", "error"]]
    fruit = table[table["status"] != "failed"].drop(columns=["error", "status"]).reset_index(drop=True)
    fruit = fruit.sort_values(["frame", "fruit"]).reset_index(drop=True)
    for c in ("dx_mm", "dy_mm", "dz_mm", "distance_mm", "centre_x_mm", "centre_y_mm", "centre_z_mm",
              "q0_x_mm", "q0_y_mm", "q0_z_mm", "valid_share", "score", "box_x", "box_y", "box_w", "box_h"):
        fruit[c] = pd.to_numeric(fruit[c], errors="coerce").astype("float64")
    ray.data.from_pandas(fruit).write_parquet(f"{out}/fruit")
    summary = {
        "frames": len(pairs),
        "failed": [{"frame": f, "error": e} for f, e in failed.itertuples(index=False)],
        "fruit": int(len(fruit)),
        "actors": actors,
        "num_gpus_per_actor": num_gpus,
        "seconds": seconds,
        "frames_per_s": len(pairs) / seconds if seconds > 0 else None,
    }
    _write_text(out, "failed.json", json.dumps(summary["failed"], indent=2))
    return summary


def main(argv: Optional[List[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--rgb", help="folder of RGB frames (pairs matched by file stem with --depth)")
    src.add_argument("--pairs", help="CSV of rgb,depth URIs")
    ap.add_argument("--depth", help="folder of depth maps (u16 PNG mm, f32 TIFF, .npy)")
    ap.add_argument("--camera", required=True, help="camera file: JSON, ROS YAML or ZED .conf (path or URI)")
    ap.add_argument("--out", required=True, help="output folder or URI")
    ap.add_argument("--actors", type=int, default=1, help="CitrusLocator actors (one Pipeline each)")
    ap.add_argument("--batch-size", type=int, default=2, help="frames per run_batch call")
    ap.add_argument("--backend", default="auto", choices=["auto", "gpu", "cpu"])
    ap.add_argument("--model", help="ONNX detector (default: colour proposals)")
    ap.add_argument("--force", action="store_true", help="reprocess frames whose JSON exists")
    ap.add_argument("--address", default=None, help="Ray cluster address (default: RAY_ADDRESS or a local Ray)")
    ap.add_argument("--num-cpus", type=int, default=None, help="CPUs of a local Ray")
    a = ap.parse_args(argv)
    import ray

    if a.rgb and not a.depth:
        ap.error("--rgb needs --depth")
    pairs = list_pairs(a.rgb, a.depth) if a.rgb else read_pairs_csv(a.pairs)
    ray.init(address=a.address, num_cpus=a.num_cpus if a.address is None else None)
    kw: Dict[str, Any] = {"backend": a.backend}
    if a.model:
        kw["model"] = a.model
    s = run_survey(pairs, a.camera, a.out, actors=a.actors, batch_size=a.batch_size, force=a.force, **kw)
    print(json.dumps(s, indent=2))
    return 1 if s["failed"] else 0


if __name__ == "__main__":
    raise SystemExit(main())
