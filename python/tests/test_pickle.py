"""Cameras, results and pipelines pickle, so that they cross process boundaries (Ray, multiprocessing)."""

import pickle

import numpy as np
import pytest

import citrus_loc as cl
from conftest import without_times
from test_bindings import read_frame


@pytest.fixture(scope="module")
def frame(scenes):
    rgb, depth = read_frame(scenes, 2)
    return rgb, depth, cl.Camera.load(scenes / "camera.json")


def again(obj):
    return pickle.loads(pickle.dumps(obj))


def test_camera_pickles():
    cam = cl.Camera(fx=1060.0, fy=1061.5, cx=959.5, cy=539.5, width=1920, height=1080)
    back = again(cam)
    assert back == cam and repr(back) == repr(cam)


def test_frame_results_pickle_with_their_fruit_and_locations(frame):
    res = cl.Pipeline(backend="cpu").run(*frame)
    assert res.fruits, "the scene holds fruit"
    back = again(res)
    assert back.to_json() == res.to_json() and repr(back) == repr(res)
    for name in ("backend", "restore_backend", "adapter", "times", "width", "height", "camera", "skipped"):
        assert getattr(back, name) == getattr(res, name), name
    for f, g in zip(res.fruits, back.fruits):
        for name in ("index", "bbox", "score", "class_name", "crop", "otsu_t", "region_area_px", "hull_area_px",
                     "hull_px", "restore"):
            assert getattr(g, name) == getattr(f, name), name
        for name in ("region", "hull", "depth_mm", "variance_mm2"):
            np.testing.assert_array_equal(getattr(g, name), getattr(f, name))
        assert g.location.to_dict() == f.location.to_dict()
        assert again(f.location).to_dict() == f.location.to_dict()


def test_segments_pickle(frame):
    rgb = frame[0]
    segs = cl.segment(rgb, cl.Pipeline(backend="cpu").detect(rgb), backend="cpu")
    assert segs
    for s, t in zip(segs, again(segs)):
        for name in ("index", "bbox", "crop", "t", "region_area", "hull_area", "hull_px", "backend"):
            assert getattr(t, name) == getattr(s, name), name
        for name in ("crcb", "region", "hull"):
            np.testing.assert_array_equal(getattr(t, name), getattr(s, name))


def test_a_pipeline_pickles_by_its_arguments(frame, tmp_path):
    pipe = cl.Pipeline(backend="cpu", k=12, width_mode="pixel-centres", margin=0.12, conf=0.3)
    back = again(pipe)
    assert repr(back) == repr(pipe) and back.detector == pipe.detector
    assert without_times(back.run(*frame).to_dict()) == without_times(pipe.run(*frame).to_dict())
    # A file it was built from is read again on load: a missing one is an error then.
    dz = tmp_path / "dz.json"
    dz.write_text('{"beta": [16.0728, 0.0028, 0.0018, 0.0264, 0.4133], "rmse_mm": null, "r2": null, "n": null}')
    data = pickle.dumps(cl.Pipeline(backend="cpu", dz_model=dz))
    dz.unlink()
    with pytest.raises(OSError, match="dz.json"):
        pickle.loads(data)


def test_a_ray_task_takes_a_camera_and_a_pipeline_and_returns_a_frame_result(frame):
    ray = pytest.importorskip("ray")
    rgb, depth, cam = frame
    pipe = cl.Pipeline(backend="cpu")
    want = pipe.run(rgb, depth, cam)

    @ray.remote
    def locate(p, r, d, c):
        return p.run(r, d, c)

    started = not ray.is_initialized()
    if started:
        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        got = ray.get(locate.remote(pipe, rgb, depth, cam))
    finally:
        if started:
            ray.shutdown()
    assert isinstance(got, cl.FrameResult) and got.camera == cam
    assert without_times(got.to_dict()) == without_times(want.to_dict())
    assert len(got.fruits) == len(want.fruits) > 0
