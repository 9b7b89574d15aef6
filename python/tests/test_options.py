"""Pipeline(...) validates exactly as the CLI does, through the same library checks, and the boxes
given, the images and the models are held to what can be right."""

import subprocess
import warnings

import numpy as np
import pytest

import citrus_loc as cl
from conftest import cli_bin
from test_bindings import read_frame


def cli_error(*args: str) -> str:
    r = subprocess.run([str(cli_bin()), *map(str, args)], capture_output=True, text=True)
    assert r.returncode != 0, args
    return r.stderr


@pytest.mark.parametrize(
    "kwargs, flags, message",
    [
        (dict(conf=2.0), ["--conf", "2"], "conf 2: expected a number in 0..1"),
        (dict(conf=float("nan")), ["--conf", "nan"], "conf NaN: expected a number in 0..1"),
        (dict(iou=-1.0), ["--iou=-1"], "iou -1: expected a number in 0..1"),
        (dict(max_det=0), ["--max-det", "0"], "max_det 0: expected at least 1 box per image"),
        (dict(tile=9), ["--tile", "9"], "tile 9: expected 1..=8 tiles per side"),
        (dict(iou=0.5), ["--iou", "0.5"], "iou 0.5: needs a model (the colour proposals do not use it)"),
        (dict(tile=2), ["--tile", "2"], "tile 2: needs a model (the colour proposals do not use it)"),
        (dict(names="x.names"), ["--names", "x.names"], "names x.names: needs a model"),
    ],
)
def test_options_are_refused_as_the_cli_refuses_them(kwargs, flags, message):
    with pytest.raises(ValueError) as e:
        cl.Pipeline(backend="cpu", **kwargs)
    assert str(e.value).startswith(message), str(e.value)
    # The CLI's words, with the flag for the parameter.
    name = message.split(" ")[0]
    flag = "--" + name.replace("_", "-")
    err = cli_error("detect", "--images", "/nonexistent", *flags)
    assert flag + message[len(name):] in err, err


def test_conf_and_max_det_apply_to_the_colour_proposals(scenes):
    rgb = cl.load_rgb(scenes / "rgb" / "frame1.png")
    every = cl.Pipeline(backend="cpu").detect(rgb)
    assert len(every) >= 2
    one = cl.Pipeline(backend="cpu", max_det=1).detect(rgb)
    np.testing.assert_array_equal(one, every[:1])
    t = float(every[:, 4].max()) + 1e-6
    assert len(cl.Pipeline(backend="cpu", conf=min(t, 1.0)).detect(rgb)) < len(every)


def test_choices_are_parsed_by_the_library():
    with pytest.raises(ValueError, match='format: "yolo" is not one of yolov5, yolov8, yolox'):
        cl.Pipeline(backend="cpu", format="yolo")
    with pytest.raises(ValueError, match='width_mode: "outer" is not one of outer-edges, pixel-centres'):
        cl.Pipeline(backend="cpu", width_mode="outer")
    assert cl.Pipeline(backend="cpu", width_mode="pixel-centres", size_mode="algorithm1").backend == "cpu"


@pytest.mark.parametrize("score", [5.0, -0.5, float("nan")])
def test_box_scores_outside_0_1_are_refused(score):
    rgb = np.zeros((48, 64, 3), np.uint8)
    depth = np.full((48, 64), 800, np.uint16)
    cam = cl.Camera(fx=500.0, fy=500.0, cx=32.0, cy=24.0, width=64, height=48)
    boxes = [[20, 10, 20, 20, score]]
    with pytest.raises(ValueError, match="boxes: box 0 has score .*expected a confidence in 0..1"):
        cl.Pipeline(backend="cpu").run(rgb, depth, cam, boxes=boxes)
    with pytest.raises(ValueError, match="boxes: box 0 has score"):
        cl.segment(rgb, boxes, backend="cpu")


def test_a_dz_model_that_cannot_be_right_is_refused(tmp_path):
    bad = tmp_path / "dz.json"
    bad.write_text('{"beta": [1e30, 0, 0, 0, 0], "rmse_mm": null, "r2": null, "n": null}')
    with pytest.raises(ValueError, match=r"dz.json.*10\.\.300 mm"):
        cl.Pipeline(backend="cpu", dz_model=bad)


def test_grey_and_bgr_frames_without_fruit_warn(scenes):
    pipe = cl.Pipeline(backend="cpu")
    rgb, depth = read_frame(scenes, 1)
    cam = cl.Camera.load(scenes / "camera.json")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(pipe.run(rgb, depth, cam).fruits) > 0
    grey = np.repeat(rgb.mean(axis=2, keepdims=True).astype(np.uint8), 3, axis=2)
    with pytest.warns(UserWarning, match="no fruit found; the image is grey"):
        assert len(pipe.detect(grey)) == 0
    with pytest.warns(UserWarning, match="no fruit found; the image is grey"):
        assert len(pipe.run(grey, depth, cam).fruits) == 0
    bgr = np.ascontiguousarray(rgb[:, :, ::-1])  # what cv2.imread gives
    with pytest.warns(UserWarning, match=r"no fruit found; the image looks like BGR.*cv2\.COLOR_BGR2RGB"):
        assert len(pipe.run(bgr, depth, cam).fruits) == 0
