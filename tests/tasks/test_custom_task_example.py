"""examples/custom_task is a real external plugin: installed with pip (into a temporary folder, not the
environment), found through its ``equiperceiver.tasks`` entry point, and run by name with the CLI."""

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "custom_task"


def test_example_plugin_installs_and_runs_through_the_cli(tmp_path):
    site = tmp_path / "site"
    pip = [
        sys.executable,
        "-m",
        "pip",
        "install",
        "--no-deps",
        "--no-build-isolation",
        "--no-index",
        "--quiet",
        "--target",
        str(site),
        str(EXAMPLE),
    ]
    done = subprocess.run(pip, capture_output=True, text=True, timeout=180, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert any("surface_normals" in p.read_text() for p in site.glob("*.dist-info/entry_points.txt"))
    # the installed copy, not the source folder, must be what runs
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)]), "OMP_NUM_THREADS": "1"}
    listed = subprocess.run(
        [sys.executable, "-m", "equiperceiver.cli", "tasks"],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=tmp_path,
    )
    assert listed.returncode == 0, listed.stderr[-2000:]
    assert "surface_normals" in listed.stdout and "ERROR" not in listed.stdout, listed.stdout
    out = tmp_path / "run"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "equiperceiver.cli",
            "run",
            "surface_normals",
            "--preset",
            "smoke",
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=240,
        env=env,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    for rel in [
        "config.yaml",
        "metrics.json",
        "summary.txt",
        "checkpoint/model.safetensors",
        "checkpoint/config.yaml",
    ]:
        assert (out / rel).is_file(), rel
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["task"] == "surface_normals" and metrics["steps"] == 2
    # normals in camera frames are invariant: EPIO gives the same numbers in random world frames (this fails
    # for NaN or inf too)
    assert abs(metrics["dataset"]["angle_mean_deg"] - metrics["random_se3"]["angle_mean_deg"]) < 1e-2
    assert list((out / "previews").glob("*.png"))
