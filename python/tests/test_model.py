"""An ONNX detector in the Pipeline (tract, kept loaded) gives the boxes of `citrus-loc detect --model`.

Uses the real models of ../shared/data (not part of the repository): prints SKIP and passes without
them, fails without them when CITRUS_REQUIRE_DATA=1.
"""

import os
from pathlib import Path

import numpy as np
import pytest

import citrus_loc as cl
from conftest import REPO, cli, load_json


def shared(rel: str) -> Path:
    root = Path(os.environ.get("CITRUS_DATA", REPO.parent / "shared" / "data"))
    p = root / rel
    if not p.exists():
        if os.environ.get("CITRUS_REQUIRE_DATA") == "1":
            pytest.fail(f"{p} is missing and CITRUS_REQUIRE_DATA=1")
        print(f"SKIP: {p} is missing")
        pytest.skip(f"SKIP: {p} is missing")
    return p


def test_model_detect_matches_cli(tmp_path):
    model, names = shared("models/yolox_nano.onnx"), shared("models/coco.names")
    image = shared("citrus/paper_fig_2dbbox.png")
    pipe = cl.Pipeline(backend="cpu", model=model, format="yolox", names=names, conf=0.1)
    assert pipe.detector == "model (tract)"
    rgb = cl.load_rgb(image)
    boxes = pipe.detect(rgb)
    again = pipe.detect(rgb)  # the same session, kept between calls
    np.testing.assert_array_equal(boxes, again)
    cli("detect", "--images", image, "--model", model, "--format", "yolox", "--names", names, "--conf", "0.1",
        "--out", tmp_path)
    want = load_json(tmp_path / "paper_fig_2dbbox.json")["detections"]
    assert len(want) > 0 and boxes.shape == (len(want), 6)
    for b, w in zip(boxes.tolist(), want):
        assert [np.float32(v) for v in b[:5]] == [np.float32(w[k]) for k in ("x", "y", "w", "h", "score")]
        assert int(b[5]) == w["class_id"]


def test_model_options_errors():
    model, names = shared("models/yolox_nano.onnx"), shared("models/coco.names")
    with pytest.raises(ValueError, match="format"):
        cl.Pipeline(backend="cpu", model=model, format="yolov9")
    with pytest.raises((ValueError, RuntimeError), match="lemon"):
        cl.Pipeline(backend="cpu", model=model, format="yolox", names=names, class_name="lemon")
    with pytest.raises(FileNotFoundError, match="nope.onnx"):
        cl.Pipeline(backend="cpu", model="/nonexistent/nope.onnx")
