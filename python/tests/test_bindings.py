"""The bindings give the CLI's answers on the same files (frame JSON, detections, masks, restoration)."""

import json
import os
import threading

import cv2
import numpy as np
import pytest

import citrus_loc as cl
from conftest import cli, load_json, without_times


def read_frame(scenes, i):
    rgb = cl.load_rgb(scenes / "rgb" / f"frame{i}.png")
    depth_u16 = cv2.imread(str(scenes / "depth" / f"frame{i}.png"), cv2.IMREAD_UNCHANGED)
    assert depth_u16.dtype == np.uint16
    return rgb, depth_u16


@pytest.fixture(scope="module")
def pipe():
    return cl.Pipeline(backend="cpu")


@pytest.fixture(scope="module")
def camera(scenes):
    return cl.Camera.load(scenes / "camera.json")


def test_load_rgb_matches_opencv(scenes):
    rgb = cl.load_rgb(scenes / "rgb" / "frame1.png")
    bgr = cv2.imread(str(scenes / "rgb" / "frame1.png"), cv2.IMREAD_COLOR)
    assert rgb.dtype == np.uint8 and rgb.shape == (1080, 1920, 3)
    np.testing.assert_array_equal(rgb, bgr[:, :, ::-1])


def test_run_matches_cli_frame_json(scenes, cli_run, pipe, camera):
    for i in (1, 2, 3):
        rgb, depth = read_frame(scenes, i)
        res = pipe.run(rgb, depth, camera)
        want = load_json(cli_run / f"frame{i}.json")
        assert want["fruits"], "the scene should hold fruit"
        assert without_times(res.to_dict()) == without_times(want)
        assert json.loads(res.to_json()) == res.to_dict()
        assert res.backend == "cpu" and set(res.times) == {"segment_ms", "restore_ms", "locate_ms", "total_ms"}
        f0, w0 = res.fruits[0], want["fruits"][0]
        assert f0.location.dx_mm == w0["location"]["dx_mm"]
        assert f0.location.distance_mm == w0["location"]["distance_mm"]
        assert f0.hull.shape == (f0.crop[3], f0.crop[2]) and f0.hull.dtype == np.bool_
        assert int(f0.hull.sum()) == f0.hull_area_px


def test_location_has_every_field_of_the_frame_json(scenes, cli_run, pipe, camera):
    """Every key of the CLI's `location` is a Location attribute with the same value, and the other
    way round (the stubs are held to these attributes by stubtest in .ci/run)."""
    keys = set()
    for i in (1, 2):
        rgb, depth = read_frame(scenes, i)
        res = pipe.run(rgb, depth, camera)
        want = load_json(cli_run / f"frame{i}.json")["fruits"]
        assert want and len(want) == len(res.fruits)
        for f, w in zip(res.fruits, want):
            for k, v in w["location"].items():
                assert hasattr(f.location, k), f"Location lacks the frame JSON's location.{k}"
                assert json.loads(json.dumps(getattr(f.location, k))) == v, k
            assert f.location.to_dict() == w["location"]
            keys |= w["location"].keys()
    # The shape fit ran on these scenes: its fields are there, with values.
    assert {"size_mode", "size_source", "size_uncertainty_mm", "fit_rms_px", "ellipse_px", "dz_source"} <= keys
    public = {n for n in dir(cl.Location) if not n.startswith("_")} - {"to_dict"}
    assert public == keys


def test_float32_depth_and_read_depth_give_the_same(scenes, pipe, camera):
    rgb, depth_u16 = read_frame(scenes, 4)
    depth_f32 = cl.read_depth(scenes / "depth" / "frame4.png")
    assert depth_f32.dtype == np.float32
    np.testing.assert_array_equal(np.isnan(depth_f32), (depth_u16 == 0) | (depth_u16 == 65535))
    a = pipe.run(rgb, depth_u16, camera).to_dict()
    b = pipe.run(rgb, depth_f32, camera).to_dict()
    c = pipe.run(rgb, np.where(np.isnan(depth_f32), 0, depth_f32).astype(np.float32), camera).to_dict()
    assert without_times(a) == without_times(b) == without_times(c)


def test_non_contiguous_inputs_are_read_right(scenes, pipe, camera):
    rgb, depth = read_frame(scenes, 5)
    want = without_times(pipe.run(rgb, depth, camera).to_dict())
    # Same pixels through strided and Fortran-order views (a copy is made once inside).
    rgb_t = np.ascontiguousarray(rgb.transpose(1, 0, 2)).transpose(1, 0, 2)
    depth_t = np.ascontiguousarray(depth.T).T
    depth_f = np.asfortranarray(cl.read_depth(scenes / "depth" / "frame5.png"))
    assert not rgb_t.flags.c_contiguous and not depth_t.flags.c_contiguous and depth_f.flags.f_contiguous
    assert without_times(pipe.run(rgb_t, depth_t, camera).to_dict()) == want
    assert without_times(pipe.run(rgb[:, :, ::-1][:, :, ::-1], depth_f, camera).to_dict()) == want


def test_contiguous_inputs_are_not_copied(pipe):
    # A 144 MB colour frame and its 192 MB depth: read in place, the peak memory of a run grows by
    # far less than either; a non-contiguous view of the same frame is copied once (the check can
    # fail). ru_maxrss is the process's peak, in KiB on Linux.
    import resource

    h, w = 6000, 8000
    rgb = np.full((h, w, 3), 7, np.uint8)
    depth = np.full((h, w), 800.0, np.float32)
    cam = cl.Camera(fx=4000.0, fy=4000.0, cx=3999.5, cy=2999.5, width=w, height=h)
    none = np.zeros((0, 6), np.float32)
    peak = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    before = peak()
    r = pipe.run(rgb, depth, cam, boxes=none)
    grown = peak() - before
    assert r.to_dict()["fruits"] == [] and grown < 40e6, f"peak grew by {grown / 1e6:.0f} MB"
    strided = rgb[:, ::-1]
    assert not strided.flags.c_contiguous
    before = peak()
    pipe.run(strided, depth, cam, boxes=none)
    assert peak() - before > 100e6, "a non-contiguous frame is copied once"


def test_run_batch_equals_run(scenes, cli_run, pipe, camera):
    frames = [(*read_frame(scenes, i), camera) for i in (1, 2, 6)]
    results = pipe.run_batch(frames)
    assert len(results) == 3
    for i, r in zip((1, 2, 6), results):
        assert without_times(r.to_dict()) == without_times(load_json(cli_run / f"frame{i}.json"))


def test_detect_matches_cli(scenes, tmp_path, pipe):
    rgb, _ = read_frame(scenes, 1)
    boxes = pipe.detect(rgb)
    cli("detect", "--images", scenes / "rgb" / "frame1.png", "--out", tmp_path)
    want = load_json(tmp_path / "frame1.json")["detections"]
    assert boxes.dtype == np.float32 and boxes.shape == (len(want), 6) and len(want) > 0
    got = [dict(x=b[0], y=b[1], w=b[2], h=b[3], score=b[4], class_id=int(b[5])) for b in boxes.tolist()]
    for g, w in zip(got, want):
        for k in ("x", "y", "w", "h", "score"):
            assert np.float32(g[k]) == np.float32(w[k]), (k, g, w)
        assert g["class_id"] == w["class_id"]


def test_given_boxes_replace_the_detector(scenes, cli_run, pipe, camera):
    rgb, depth = read_frame(scenes, 2)
    boxes = pipe.detect(rgb)
    a = without_times(pipe.run(rgb, depth, camera, boxes=boxes).to_dict())
    want = without_times(load_json(cli_run / "frame2.json"))
    # Given boxes carry no class name (the colour proposals call theirs "citrus"); all else is the same.
    assert [f.pop("class_name") for f in a["fruits"]] == [None] * len(want["fruits"])
    assert [f.pop("class_name") for f in want["fruits"]] == ["citrus"] * len(want["fruits"])
    assert a == want


def test_segment_masks_match_cli_pngs(scenes, tmp_path, pipe):
    rgb, _ = read_frame(scenes, 3)
    boxes = pipe.detect(rgb)
    (tmp_path / "boxes.json").write_text(json.dumps([dict(x=float(b[0]), y=float(b[1]), w=float(b[2]), h=float(b[3]))
                                                     for b in boxes]))
    out = tmp_path / "seg"
    cli("segment", "--rgb", scenes / "rgb" / "frame3.png", "--boxes", tmp_path / "boxes.json", "--out", out,
        "--backend", "cpu")
    report = load_json(out / "segment.json")
    segs = cl.segment(rgb, boxes[:, :4], backend="cpu")
    assert len(segs) == len(report["boxes"]) == len(boxes)
    for s, r in zip(segs, report["boxes"]):
        assert s.t == r["t"] and s.region_area == r["region_area"] and s.hull_area == r["hull_area"]
        assert list(s.crop) == [r["crop"][k] for k in ("x", "y", "w", "h")]
        assert s.hull_px == r["hull"]
        for mask, png in ((s.region, r["region_png"]), (s.hull, r["hull_png"])):
            want = cv2.imread(str(out / png), cv2.IMREAD_GRAYSCALE) > 0
            assert mask.dtype == np.bool_
            np.testing.assert_array_equal(mask, want)
        np.testing.assert_array_equal(s.crcb, cv2.imread(str(out / r["crcb_png"]), cv2.IMREAD_GRAYSCALE))


@pytest.mark.parametrize("method", ["kriging", "idw"])
def test_restore_matches_cli(scenes, tmp_path, pipe, method):
    rgb, depth = read_frame(scenes, 1)
    s = cl.segment(rgb, pipe.detect(rgb)[:1, :4], backend="cpu")[0]
    x, y, w, h = s.crop
    depth_crop = np.ascontiguousarray(depth[y:y + h, x:x + w])
    cv2.imwrite(str(tmp_path / "depth.png"), depth_crop)
    cv2.imwrite(str(tmp_path / "region.png"), s.hull.astype(np.uint8) * 255)
    cv2.imwrite(str(tmp_path / "observed.png"), s.region.astype(np.uint8) * 255)
    out = tmp_path / "out"
    cli("restore", "--depth", tmp_path / "depth.png", "--region", tmp_path / "region.png", "--observed",
        tmp_path / "observed.png", "--method", method, "--out", out, "--backend", "cpu")
    got, var = cl.restore(depth_crop, s.hull, observed=s.region.astype(np.uint8), method=method, backend="cpu")
    assert got.dtype == np.float32 and got.shape == depth_crop.shape
    np.testing.assert_array_equal(got, np.load(out / "restored_depth_mm.npy"))
    if method == "kriging":
        np.testing.assert_array_equal(var, np.load(out / "variance_mm2.npy"))
        restored = s.hull & (depth_crop == 0)
        assert np.isfinite(got[restored]).mean() > 0.9
    else:
        assert var is None


def test_the_gil_is_released(scenes, pipe, camera):
    rgb, depth = read_frame(scenes, 1)
    ticks = []
    stop = threading.Event()

    def tick():
        while not stop.is_set():
            ticks.append(1)
            stop.wait(0.001)

    t = threading.Thread(target=tick)
    t.start()
    try:
        n0 = len(ticks)
        pipe.run(rgb, depth, camera)
        during = len(ticks) - n0
    finally:
        stop.set()
        t.join()
    assert during > 5, "another Python thread should run while the chain computes"


def gpu_pipeline():
    """A Pipeline on any GPU adapter (lavapipe counts); skipped without one unless CITRUS_REQUIRE_GPU=1."""
    try:
        return cl.Pipeline(backend="gpu")
    except RuntimeError as e:
        if os.environ.get("CITRUS_REQUIRE_GPU") == "1":
            raise
        pytest.skip(f"SKIP: no GPU adapter ({e})")


def test_gpu_run_matches_cli(scenes, tmp_path, camera):
    gpu = gpu_pipeline()
    assert gpu.backend == "gpu"
    out = tmp_path / "cli_gpu"
    rgb_dir = tmp_path / "rgb"
    rgb_dir.mkdir()
    (rgb_dir / "frame3.png").write_bytes((scenes / "rgb" / "frame3.png").read_bytes())
    cli("run", "--rgb", rgb_dir / "frame3.png", "--depth", scenes / "depth" / "frame3.png", "--camera",
        scenes / "camera.json", "--out", out, "--backend", "gpu")
    rgb, depth = read_frame(scenes, 3)
    res = gpu.run(rgb, depth, camera)
    want = load_json(out / "frame3.json")
    assert want["segment_backend"]["backend"] == "gpu" and res.backend == "gpu"
    assert without_times(res.to_dict()) == without_times(want)


def test_q0_depth_changes_the_distance_only(scenes, pipe, camera):
    """`q0_depth="pixel"` (the paper's rule) reads Q0's depth from its pixel alone: the distances move,
    the diameters do not; a wrong name is refused naming the parameter."""
    paper = cl.Pipeline(backend="cpu", q0_depth="pixel")
    rgb, depth = read_frame(scenes, 1)
    a, b = pipe.run(rgb, depth, camera).fruits, paper.run(rgb, depth, camera).fruits
    assert a and len(a) == len(b)
    assert [f.location.dx_mm for f in a] == [f.location.dx_mm for f in b]
    assert any(f.location.distance_mm != g.location.distance_mm for f, g in zip(a, b))
    with pytest.raises(ValueError, match='q0_depth: "centre" is not one of surface, pixel'):
        cl.Pipeline(backend="cpu", q0_depth="centre")
