"""Every bad input raises ValueError naming the argument; model failures raise RuntimeError."""

import numpy as np
import pytest

import citrus_loc as cl

H, W = 48, 64


@pytest.fixture(scope="module")
def pipe():
    return cl.Pipeline(backend="cpu")


@pytest.fixture
def frame():
    rgb = np.zeros((H, W, 3), np.uint8)
    rgb[10:30, 20:40] = (230, 120, 20)
    depth = np.full((H, W), 800, np.uint16)
    cam = cl.Camera(fx=500.0, fy=500.0, cx=W / 2, cy=H / 2, width=W, height=H)
    return rgb, depth, cam


def test_good_small_frame_runs(pipe, frame):
    res = pipe.run(*frame, boxes=[[20, 10, 20, 20]])
    assert len(res.fruits) == 1 and res.fruits[0].location.distance_mm is not None


@pytest.mark.parametrize(
    "bad, arg, words",
    [
        (np.zeros((H, W, 3), np.float32), "rgb", "uint8"),
        (np.zeros((H, W), np.uint8), "rgb", "(H, W, 3)"),
        (np.zeros((H, W, 4), np.uint8), "rgb", "4 channels"),
        ([[0, 0, 0]], "rgb", "numpy array"),
    ],
)
def test_bad_rgb(pipe, frame, bad, arg, words):
    _, depth, cam = frame
    with pytest.raises(ValueError, match=arg) as e:
        pipe.run(bad, depth, cam)
    assert words in str(e.value)


@pytest.mark.parametrize(
    "bad, words",
    [
        (np.zeros((H + 1, W), np.uint16), "differs from the colour image"),
        (np.zeros((H, W), np.int32), "uint16 or float32"),
        (np.zeros((H, W, 1), np.float32), "2-D"),
    ],
)
def test_bad_depth(pipe, frame, bad, words):
    rgb, _, cam = frame
    with pytest.raises(ValueError, match="depth") as e:
        pipe.run(rgb, bad, cam)
    assert words in str(e.value)


def test_camera_for_another_resolution(pipe, frame):
    rgb, depth, _ = frame
    cam = cl.Camera(fx=500.0, fy=500.0, cx=50.0, cy=40.0, width=W * 2, height=H * 2)
    with pytest.raises(ValueError, match="camera: camera is for 128x96 images but the frame is 64x48"):
        pipe.run(rgb, depth, cam)


def test_camera_must_be_a_camera(pipe, frame):
    rgb, depth, _ = frame
    with pytest.raises(ValueError, match="camera: expected a citrus_loc.Camera"):
        pipe.run(rgb, depth, {"fx": 1.0})


@pytest.mark.parametrize("field", ["fx", "fy", "cx", "cy"])
def test_nan_intrinsics(field):
    kw = dict(fx=500.0, fy=500.0, cx=32.0, cy=24.0, width=W, height=H)
    kw[field] = float("nan")
    with pytest.raises(ValueError, match=f"camera: {field} = NaN is not a finite number"):
        cl.Camera(**kw)


def test_camera_outside_principal_point():
    with pytest.raises(ValueError, match="cx = 100 px is outside the image width 64"):
        cl.Camera(fx=500.0, fy=500.0, cx=100.0, cy=24.0, width=W, height=H)


def test_boxes_outside_the_frame(frame):
    rgb, _, _ = frame
    with pytest.raises(ValueError, match=r"boxes: box 1 .* lies wholly outside the 64x48 frame"):
        cl.segment(rgb, [[20, 10, 20, 20], [500, 10, 20, 20]], backend="cpu")
    with pytest.raises(ValueError, match="boxes: box 0 .* positive size"):
        cl.segment(rgb, [[20, 10, 0, 20]], backend="cpu")
    with pytest.raises(ValueError, match="boxes: expected N x 4"):
        cl.segment(rgb, [[20, 10, 20]], backend="cpu")


def test_pipeline_leaves_out_boxes_outside_like_the_cli(pipe, frame):
    res = pipe.run(*frame, boxes=[[20, 10, 20, 20], [500, 10, 20, 20]])
    assert [f.index for f in res.fruits] == [0]
    assert res.skipped[0][0] == 1 and "outside" in res.skipped[0][1]


def test_bad_restore_inputs(frame):
    _, depth, _ = frame
    region = np.zeros((H, W), bool)
    region[10:30, 20:40] = True
    with pytest.raises(ValueError, match="region: shape"):
        cl.restore(depth, region[:-1])
    with pytest.raises(ValueError, match="region: expected a bool or uint8 mask"):
        cl.restore(depth, region.astype(np.float64))
    with pytest.raises(ValueError, match="observed: shape"):
        cl.restore(depth, region, observed=region[:, :-1])
    with pytest.raises(ValueError, match="k must be in"):
        cl.restore(depth, region, k=0)
    with pytest.raises(ValueError, match="method"):
        cl.restore(depth, region, method="magic")
    with pytest.raises(ValueError, match="variogram"):
        cl.restore(depth, region, variogram="cubic")


def test_bad_options():
    with pytest.raises(ValueError, match="backend: \"fast\" is not one of auto, gpu, cpu"):
        cl.Pipeline(backend="fast")
    with pytest.raises(ValueError, match="k:"):
        cl.Pipeline(backend="cpu", k=0)
    with pytest.raises(ValueError, match="tile 2: needs a model"):
        cl.Pipeline(backend="cpu", tile=2)


def test_missing_files():
    with pytest.raises(OSError, match="no-such-camera.json"):
        cl.Camera.load("/nonexistent/no-such-camera.json")
    with pytest.raises(OSError):
        cl.load_rgb("/nonexistent/x.png")


def test_model_failure_is_a_runtime_error(tmp_path):
    bad = tmp_path / "broken.onnx"
    bad.write_bytes(b"this is not an ONNX model")
    with pytest.raises(RuntimeError, match="broken.onnx"):
        cl.Pipeline(backend="cpu", model=bad)


def test_run_batch_names_the_frame(pipe, frame):
    rgb, depth, cam = frame
    with pytest.raises(ValueError, match=r"frames\[1\]\.depth"):
        pipe.run_batch([(rgb, depth, cam), (rgb, depth[:-1], cam)])
    with pytest.raises(ValueError, match=r"frames\[0\]: expected a tuple"):
        pipe.run_batch([[rgb, depth, cam]])
