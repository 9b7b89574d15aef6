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


def test_tracker_over_pipeline_results_matches_the_json_path(drive_by, tmp_path):
    """Pipeline.run over the drive-by's files, tracked, gives the tracks of `citrus-loc run` on the
    same files, replayed from its frame JSON; and the ids and views of `run --track`. (The demo's
    own run/ is not the same input: it ran on the depth before it was rounded to the mm PNG.)"""
    stems = load_json(drive_by / "run" / "tracks.json")["frames"]
    files = ("--rgb", drive_by / "rgb", "--depth", drive_by / "depth", "--camera", drive_by / "camera.json")
    cli("run", *files, "--out", tmp_path / "run", "--backend", "cpu")
    cli("run", *files, "--out", tmp_path / "tracked", "--backend", "cpu", "--track")
    pipe = cl.Pipeline(backend="cpu")
    cam = cl.Camera.load(drive_by / "camera.json")
    by_pipe, by_json = cl.Tracker(), cl.Tracker()
    for stem in stems:
        rgb = cl.load_rgb(drive_by / "rgb" / f"{stem}.png")
        depth = cv2.imread(str(drive_by / "depth" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
        by_pipe.update(pipe.run(rgb, depth, cam))
        by_json.update(load_json(tmp_path / "run" / f"{stem}.json"))
    assert by_pipe.counted()
    same_tracks(by_pipe.counted(), by_json.counted())
    # `run --track` rewrites each frame JSON after reading it back, and the root crate's serde_json
    # parses floats without float_roundtrip: its figures may differ from these in the last bit.
    cli_tracks = load_json(tmp_path / "tracked" / "tracks.json")["tracks"]
    ours = by_pipe.counted()
    assert [(t["track_id"], t["views"], t["best"]) for t in ours] == [
        (t["track_id"], t["views"], t["best"]) for t in cli_tracks
    ]
    for a, b in zip(ours, cli_tracks):
        assert a["dx_mm"] == pytest.approx(b["dx_mm"], rel=1e-12) and a["dy_mm"] == pytest.approx(b["dy_mm"], rel=1e-12)


def test_bad_tracker_input_names_the_argument():
    with pytest.raises(ValueError, match="min_hits"):
        cl.Tracker(min_hits=0)
    with pytest.raises(ValueError, match="result"):
        cl.Tracker().update({"fruits": []})
    assert json.loads(json.dumps(cl.Tracker().counted())) == []
