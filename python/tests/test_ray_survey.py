"""examples/ray_survey.py on a local Ray over six frames gives the CLI's frame JSON and fruit table."""

import importlib.util
import json
from pathlib import Path

import pytest

from conftest import REPO, load_json, without_times

ray = pytest.importorskip("ray")
pd = pytest.importorskip("pandas")


def survey_module():
    spec = importlib.util.spec_from_file_location("ray_survey", REPO / "python" / "examples" / "ray_survey.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_ray_survey_matches_cli(scenes, cli_run, tmp_path, local_ray):
    rs = survey_module()
    pairs = rs.list_pairs(str(scenes / "rgb"), str(scenes / "depth"))
    assert [p[0] for p in pairs] == [f"frame{i}" for i in range(1, 7)]
    out = tmp_path / "survey"
    s = rs.run_survey(pairs, str(scenes / "camera.json"), str(out), actors=2, batch_size=2, backend="cpu")
    assert s["frames"] == 6 and s["failed"] == [] and s["num_gpus_per_actor"] == 0.0
    total = 0
    for stem, _, _ in pairs:
        got = load_json(out / "frames" / f"{stem}.json")
        want = load_json(cli_run / f"{stem}.json")
        assert without_times(got) == without_times(want), stem
        total += len(want["fruits"])
    table = pd.read_parquet(out / "fruit")
    assert len(table) == total == s["fruit"] > 0
    for stem, _, _ in pairs:
        want = load_json(cli_run / f"{stem}.json")["fruits"]
        rows = table[table["frame"] == stem].sort_values("fruit")
        assert rows["fruit"].tolist() == [f["index"] for f in want]
        for (_, r), f in zip(rows.iterrows(), want):
            for col, v in (("dx_mm", f["location"]["dx_mm"]), ("distance_mm", f["location"]["distance_mm"])):
                assert (pd.isna(r[col]) and v is None) or r[col] == v
    assert json.loads((out / "failed.json").read_text()) == []

    # A rerun resumes: every frame's JSON exists, so nothing is recomputed and the table is the same.
    before = {p: p.stat().st_mtime_ns for p in (out / "frames").glob("*.json")}
    s2 = rs.run_survey(pairs, str(scenes / "camera.json"), str(out / "."), actors=1, backend="cpu")
    assert s2["fruit"] == total and s2["failed"] == []
    assert {p: p.stat().st_mtime_ns for p in (out / "frames").glob("*.json")} == before


def test_ray_survey_reports_a_bad_frame_and_goes_on(scenes, tmp_path, local_ray):
    rs = survey_module()
    pairs = rs.list_pairs(str(scenes / "rgb"), str(scenes / "depth"))[:2]
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    pairs.append(("broken", str(bad), pairs[0][2]))
    out = tmp_path / "survey"
    s = rs.run_survey(pairs, str(scenes / "camera.json"), str(out), actors=1, backend="cpu")
    assert [f["frame"] for f in s["failed"]] == ["broken"] and "bad.png" in s["failed"][0]["error"]
    assert sorted(p.name for p in (out / "frames").glob("*.json")) == ["frame1.json", "frame2.json"]
    assert Path(out / "failed.json").exists()
