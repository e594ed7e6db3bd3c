"""Real faults: kill -9 of a training process, a kill inside the checkpoint swap, a full disk (issue 13)."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from equiperceiver.cli import main
from equiperceiver.train.checkpoint import find_checkpoint, load_trainer_state
from equiperceiver.train.runner import run_task

ROOT = Path(__file__).resolve().parents[2]
TASK = str(ROOT / "tasks" / "stereo_depth")
OVERRIDES = [
    "train.steps=4",
    "train.checkpoint_every=2",
    "train.threads=1",
]  # bit-identical needs one thread count
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}


@pytest.fixture(scope="module")
def full_run(tmp_path_factory):
    """The uninterrupted run the faulted ones must reproduce."""
    return run_task(
        TASK,
        preset="smoke",
        overrides=OVERRIDES,
        out_dir=tmp_path_factory.mktemp("full") / "run",
        progress=False,
    )


def _weights(run: Path) -> dict:
    return load_file(str(find_checkpoint(run) / "model.safetensors"))


def _assert_same_weights(a: Path, b: Path) -> None:
    wa, wb = _weights(a), _weights(b)
    assert wa.keys() == wb.keys()
    different = [k for k in wa if not torch.equal(wa[k], wb[k])]
    assert not different, f"weights differ from the uninterrupted run: {different[:5]}"


def _start(script: str, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(script), *args],
        env=ENV,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


HANG_AT_STEP_3 = """
    import sys, time
    from pathlib import Path
    import equiperceiver.tasks.registry as registry
    from equiperceiver.cli import main

    task, out, marker = sys.argv[1:4]
    module = sys.modules[registry.load_task(task).build.__module__]
    original = module.StereoDepthTask.training_loss

    def hang(self, model, batch, *, step):
        if step == 3:  # the checkpoint of step 2 is on disk: tell the test, then wait to be killed
            Path(marker).write_text("at step 3")
            time.sleep(600)
        return original(self, model, batch, step=step)

    module.StereoDepthTask.training_loss = hang
    sys.exit(main(["run", task, "--preset", "smoke", "--out", out, "--quiet", *sys.argv[4:]]))
"""


def test_kill_9_then_resume_reproduces_the_uninterrupted_weights(full_run, tmp_path):
    out, marker = tmp_path / "cut", tmp_path / "at_step_3"
    proc = _start(HANG_AT_STEP_3, TASK, str(out), str(marker), *OVERRIDES)
    deadline = time.monotonic() + 240
    while not marker.exists():
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "the training subprocess never reached step 3"
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    assert load_trainer_state(out / "checkpoint")["step"] == 2 and not (out / "metrics.json").exists()
    assert main(["run", TASK, "--out", str(out), "--resume", "--quiet"]) == 0
    assert load_trainer_state(out / "checkpoint")["step"] == 4
    _assert_same_weights(full_run, out)


KILL_IN_THE_SWAP = """
    import os, signal, sys
    import equiperceiver.train.checkpoint as checkpoint
    from equiperceiver.cli import main

    real_replace = os.replace

    def replace(src, dst):
        # the second rename of a swap (tmp -> checkpoint while checkpoint.old exists): die just before it
        if str(src).endswith(".tmp") and os.path.exists(str(dst) + ".old"):
            os.kill(os.getpid(), signal.SIGKILL)
        real_replace(src, dst)

    checkpoint.os.replace = replace
    task, out = sys.argv[1:3]
    sys.exit(main(["run", task, "--preset", "smoke", "--out", out, "--quiet", *sys.argv[3:]]))
"""


def test_a_kill_between_the_swap_renames_is_recovered(full_run, tmp_path, capsys):
    out = tmp_path / "cut"
    proc = _start(KILL_IN_THE_SWAP, TASK, str(out), *OVERRIDES)
    _, err = proc.communicate(timeout=240)
    assert proc.returncode == -signal.SIGKILL, err[-3000:]
    # the final save (step 4) was cut after checkpoint -> checkpoint.old: both complete copies, no checkpoint/
    assert not (out / "checkpoint").exists()
    assert (out / "checkpoint.old").is_dir() and (out / "checkpoint.tmp").is_dir()
    snapshot = tmp_path / "snapshot"
    shutil.copytree(out, snapshot)
    # eval recovers the newer, complete .tmp
    assert main(["eval", str(out), "--out", str(tmp_path / "eval"), "--quiet"]) == 0
    assert "recovered" in capsys.readouterr().err
    assert load_trainer_state(out / "checkpoint")["step"] == 4
    _assert_same_weights(full_run, out)
    # --resume recovers the same way (nothing left to train) and finishes the run
    assert main(["run", TASK, "--out", str(snapshot), "--resume", "--quiet"]) == 0
    assert load_trainer_state(snapshot / "checkpoint")["step"] == 4
    _assert_same_weights(full_run, snapshot)


def test_an_incomplete_tmp_falls_back_to_the_old_checkpoint(full_run, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(full_run, run)
    os.replace(run / "checkpoint", run / "checkpoint.old")
    shutil.copytree(run / "checkpoint.old", run / "checkpoint.tmp")
    model = run / "checkpoint.tmp" / "model.safetensors"
    model.write_bytes(model.read_bytes()[:100])  # a write cut short: the manifest no longer matches
    assert find_checkpoint(run) == run / "checkpoint"
    assert load_trainer_state(run)["step"] == 4
    _assert_same_weights(full_run, run)


DISK_FULL = """
    import resource, signal, sys
    import numpy as np
    import open3d as o3d
    from equiperceiver.reconstruct.outputs import write_mesh_ply, write_point_cloud_ply

    out = sys.argv[1]
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a full disk: writes fail with EFBIG instead of killing us
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.random.default_rng(0).random((50000, 3))))
    mesh = o3d.geometry.TriangleMesh.create_sphere(resolution=60)
    resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))
    failures = 0
    for name, write, obj in (
        ("points.ply", write_point_cloud_ply, cloud),
        ("mesh.ply", write_mesh_ply, mesh),
    ):
        try:
            write(f"{out}/{name}", obj)
        except OSError as err:
            failures += 1
            print(err)
    sys.exit(0 if failures == 2 else 3)
"""


def test_a_full_disk_leaves_no_corrupt_ply(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    proc = _start(DISK_FULL, str(out))
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stdout + stderr[-2000:]
    lines = stdout.strip().splitlines()
    assert len(lines) == 2 and all(
        "writing failed" in line and "nothing was written" in line for line in lines
    ), stdout
    assert "points.ply" in lines[0] and "mesh.ply" in lines[1]
    assert list(out.iterdir()) == []  # neither a truncated file under the final name nor a temporary file


def test_a_full_disk_during_reconstruct_is_one_line(tmp_path):
    """The whole command under a file-size limit: exit 1, one line, no temporary or truncated file left."""
    from equiperceiver.reconstruct.synthetic import write_capture_colmap_model, write_synthetic_capture

    cap = write_synthetic_capture(tmp_path / "scene", num_views=4, height=48, width=64, seed=3)
    model = write_capture_colmap_model(
        cap, tmp_path / "scene" / "colmap" / "sparse" / "0", units_per_metre=1.0
    )
    out = tmp_path / "out"
    script = """
        import resource, signal, sys
        from equiperceiver.cli import main
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))
        sys.exit(main(sys.argv[1:]))
    """
    proc = _start(
        script,
        "reconstruct",
        str(model),
        "--images",
        str(cap.image_dir),
        "--depth-source",
        "gt",
        "--mesh",
        "none",
        "--metric",
        "--out",
        str(out),
        "--no-progress",
    )
    _, err = proc.communicate(timeout=240)
    errors = [line for line in err.splitlines() if "error:" in line]
    assert proc.returncode == 1 and len(errors) == 1 and "Traceback" not in err, err[-3000:]
    assert "equiperceiver reconstruct: error:" in errors[0]
    assert "File too large" in errors[0] or "writing failed" in errors[0], errors[0]
    leftovers = [p.name for p in out.rglob(".*")]
    assert not leftovers, leftovers
    ply = out / "points.ply"
    if ply.exists():  # whatever was renamed into place is complete
        import open3d as o3d

        assert len(o3d.io.read_point_cloud(str(ply)).points) > 0
