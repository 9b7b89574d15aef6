"""cl.Tracker gives the CLI's tracks: replayed over `demo --sequence`'s frame JSON (dicts) and over
`Pipeline.run` results on the same frames."""

import json

import cv2
import pytest

import citrus_loc as cl
from conftest import cli, load_json


@pytest.fixture(scope="module")
def drive_by(tmp_path_factory):
    out = tmp_path_factory.mktemp("drive_by")
    cli("demo", "--sequence", 6, "--seed", 3, "--out", out, "--backend", "cpu", "--json")
    return out


def same_tracks(ours, theirs):
    assert [t["track_id"] for t in ours] == [t["track_id"] for t in theirs]
    for a, b in zip(ours, theirs):
        assert a["views"] == b["views"] and a["best"] == b["best"]
        assert a["dx_mm"] == b["dx_mm"] and a["dy_mm"] == b["dy_mm"]


def test_tracker_over_frame_json_matches_the_cli(drive_by):
    tracks = load_json(drive_by / "run" / "tracks.json")
    assert tracks["counted_fruit"] == len(tracks["tracks"]) > 0
    t = cl.Tracker()
    for stem in tracks["frames"]:
        frame = load_json(drive_by / "run" / f"{stem}.json")
        ids = t.update(frame)
        assert len(ids) == len(frame["fruits"])
        assert all(i is None or isinstance(i, int) for i in ids)
    assert t.frames == len(tracks["frames"])
    same_tracks(t.counted(), tracks["tracks"])


@pytest.mark.xfail(
    strict=True,
    reason="known: Pipeline.run's sizes differ from the CLI run's by about 0.003 mm on this drive-by, so one "
    "track's median d_x differs; open in the tracking issue",
)
def test_tracker_over_pipeline_results_matches_the_json_path(drive_by):
    tracks = load_json(drive_by / "run" / "tracks.json")
    pipe = cl.Pipeline(backend="cpu")
    cam = cl.Camera.load(drive_by / "camera.json")
    t = cl.Tracker()
    for stem in tracks["frames"]:
        rgb = cl.load_rgb(drive_by / "rgb" / f"{stem}.png")
        depth = cv2.imread(str(drive_by / "depth" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        t.update(pipe.run(rgb, depth, cam))
    same_tracks(t.counted(), tracks["tracks"])


def test_bad_tracker_input_names_the_argument():
    with pytest.raises(ValueError, match="min_hits"):
        cl.Tracker(min_hits=0)
    with pytest.raises(ValueError, match="result"):
        cl.Tracker().update({"fruits": []})
    assert json.loads(json.dumps(cl.Tracker().counted())) == []
