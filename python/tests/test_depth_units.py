"""Depth units are checked as the CLI checks them (the library's check_depth_scale): metres or
centimetres given as millimetres raise ValueError naming the likely cause; allow_odd_depth=True
(the CLI's --allow-odd-depth) turns it into a warning."""

import re
import subprocess
import warnings

import cv2
import numpy as np
import pytest

import citrus_loc as cl
from conftest import cli_bin
from test_bindings import read_frame


@pytest.fixture(scope="module")
def frame(scenes):
    rgb, depth = read_frame(scenes, 5)
    return rgb, depth, cl.Camera.load(scenes / "camera.json")


@pytest.fixture(scope="module")
def pipe():
    return cl.Pipeline(backend="cpu")


@pytest.mark.parametrize("dtype", [np.uint16, np.float32])
def test_millimetres_pass_without_a_warning(frame, pipe, dtype):
    rgb, depth, cam = frame
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = pipe.run(rgb, depth.astype(dtype), cam)
    assert res.fruits and all(f.location.distance_mm for f in res.fruits)


def test_metres_are_refused_naming_the_cause(frame, pipe):
    rgb, depth, cam = frame
    with pytest.raises(ValueError, match=r"^depth: .*look like metres.*depth \* 1000.*allow_odd_depth=True"):
        pipe.run(rgb, depth.astype(np.float32) / 1000, cam)


@pytest.mark.parametrize("cm", [lambda d: (d // 10).astype(np.uint16), lambda d: d.astype(np.float32) / 10])
def test_centimetres_are_refused_naming_the_cause(frame, pipe, cm):
    rgb, depth, cam = frame
    with pytest.raises(ValueError, match=r"^depth: .*look like centimetres.*depth \* 10\)"):
        pipe.run(rgb, cm(depth), cam)


def test_run_batch_names_the_frame(frame, pipe):
    rgb, depth, cam = frame
    with pytest.raises(ValueError, match=r"^frames\[1\]\.depth: .*metres"):
        pipe.run_batch([(rgb, depth, cam), (rgb, depth.astype(np.float32) / 1000, cam)])


def test_a_large_frame_in_metres_is_refused_too(pipe):
    """Over 2 Mpx the check reads a regular subsample (so that the frame is not copied)."""
    h, w = 2000, 3000
    cam = cl.Camera(fx=2000.0, fy=2000.0, cx=1499.5, cy=999.5, width=w, height=h)
    depth = np.full((h, w), 0.8, np.float32)
    with pytest.raises(ValueError, match=r"median depth 0\.800 mm.*metres"):
        pipe.run(np.zeros((h, w, 3), np.uint8), depth, cam, boxes=np.zeros((0, 6), np.float32))
    pipe.run(np.zeros((h, w, 3), np.uint8), depth * 1000, cam, boxes=[[1000, 800, 100, 100]])


def test_allow_odd_depth_warns_and_goes_on(frame):
    rgb, depth, cam = frame
    pipe = cl.Pipeline(backend="cpu", allow_odd_depth=True)
    with pytest.warns(UserWarning, match=r"^depth: depth is implausible: .*look like metres"):
        res = pipe.run(rgb, depth.astype(np.float32) / 1000, cam)
    assert isinstance(res, cl.FrameResult)
    # The opt-out survives pickling (Pipeline pickles by its arguments).
    import pickle

    with pytest.warns(UserWarning, match="metres"):
        pickle.loads(pickle.dumps(pipe)).run(rgb, depth.astype(np.float32) / 1000, cam)


def test_the_cli_finds_the_same(frame, pipe, scenes, tmp_path):
    """The same check as `citrus-loc run` on the same centimetre PNG: the same figures and cause."""
    rgb, depth, cam = frame
    for d in ("rgb", "depth"):
        (tmp_path / d).mkdir()
    cv2.imwrite(str(tmp_path / "rgb" / "f.png"), rgb[:, :, ::-1])
    cv2.imwrite(str(tmp_path / "depth" / "f.png"), (depth // 10).astype(np.uint16))
    with pytest.raises(ValueError) as e:
        pipe.run(rgb, (depth // 10).astype(np.uint16), cam)
    found = re.search(r"implausible: (.*); pass", str(e.value)).group(1)
    r = subprocess.run(
        [str(cli_bin()), "run", "--rgb", tmp_path / "rgb", "--depth", tmp_path / "depth", "--camera",
         scenes / "camera.json", "--out", tmp_path / "out", "--backend", "cpu"],
        capture_output=True, text=True,
    )
    assert r.returncode != 0 and found in r.stderr and "--depth-scale 10" in r.stderr, r.stderr
