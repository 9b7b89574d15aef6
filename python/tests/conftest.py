"""Shared fixtures: the built CLI and synthetic RGB-D scenes written by `citrus-loc demo`."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def cli_bin() -> Path:
    p = Path(os.environ.get("CITRUS_LOC_BIN", REPO / "target" / "release" / "citrus-loc"))
    if not p.exists():
        pytest.fail(f"the citrus-loc binary {p} is missing: build it (cargo build --release) or set CITRUS_LOC_BIN")
    return p


def cli(*args: str) -> str:
    """Runs the CLI and returns its stdout; a failure shows its stderr."""
    r = subprocess.run([str(cli_bin()), *map(str, args)], capture_output=True, text=True)
    if r.returncode != 0:
        raise AssertionError(f"citrus-loc {' '.join(map(str, args))} failed ({r.returncode}):\n{r.stderr}")
    return r.stdout


def without_times(record: dict) -> dict:
    """The frame JSON less its wall-clock times and GPU figures, the parts that differ from run to
    run, and less the provenance (input files and settings) that only the command line records."""
    d = dict(record)
    d.pop("times", None)
    d.pop("gpu", None)
    d.pop("provenance", None)
    return d


def load_json(p: Path) -> dict:
    return json.loads(Path(p).read_text())


@pytest.fixture(scope="session")
def scenes(tmp_path_factory) -> Path:
    """Six synthetic 1920x1080 frames (seeds 1..6, 4 fruit each) as rgb/, depth/ and camera.json."""
    root = tmp_path_factory.mktemp("scenes")
    for seed in range(1, 7):
        d = root / f"demo{seed}"
        cli("demo", "--seed", seed, "--fruit", 4, "--out", d, "--backend", "cpu", "--json")
        for kind in ("rgb", "depth"):
            (root / kind).mkdir(exist_ok=True)
            shutil.copy(d / kind / "scene.png", root / kind / f"frame{seed}.png")
        shutil.copy(d / "camera.json", root / "camera.json")
        shutil.rmtree(d)
    return root


@pytest.fixture(scope="session")
def cli_run(scenes, tmp_path_factory) -> Path:
    """`citrus-loc run` over the six scenes on the CPU backend; its output folder."""
    out = tmp_path_factory.mktemp("cli_run")
    cli("run", "--rgb", scenes / "rgb", "--depth", scenes / "depth", "--camera", scenes / "camera.json",
        "--out", out, "--backend", "cpu")
    return out
