"""End to end on the stereo-depth smoke preset: artefacts, resume, eval reproducibility, DDP."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from equiperceiver.train.checkpoint import load_trainer_state
from equiperceiver.train.runner import evaluate_checkpoint, run_task

TASK = "tasks/stereo_depth"
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("smoke")
    return run_task(ROOT / TASK, preset="smoke", out_dir=out / "run", progress=False)


def test_smoke_run_writes_every_artefact(smoke_run):
    out = smoke_run
    for rel in [
        "config.yaml",
        "metrics.json",
        "summary.txt",
        "checkpoint/model.safetensors",
        "checkpoint/config.yaml",
        "checkpoint/trainer.pt",
    ]:
        assert (out / rel).is_file(), rel
    assert list((out / "tb").glob("events.out.tfevents.*"))
    pngs = list((out / "previews").glob("*.png"))
    assert pngs
    from PIL import Image

    with Image.open(pngs[0]) as im:
        assert im.size == (4 * 32, 2 * 32)  # image | GT | prediction | error, one row per input view
    metrics = json.loads((out / "metrics.json").read_text())
    names = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]
    for section in ("dataset", "random_se3", "reference"):
        for n in names:
            assert n in metrics[section] and f"{n}_median_scaled" in metrics[section], (section, n)
    assert metrics["steps"] == 3 and metrics["num_images"] == 4
    # EPIO: identical numbers in random world frames (float32 noise only)
    for n in names:
        assert abs(metrics["dataset"][n] - metrics["random_se3"][n]) <= 1e-4 * max(
            1.0, abs(metrics["dataset"][n])
        )
    assert load_trainer_state(out / "checkpoint")["step"] == 3


def test_eval_of_checkpoint_reproduces_run_metrics(smoke_run, tmp_path):
    metrics = evaluate_checkpoint(smoke_run, out_dir=tmp_path / "eval", progress=False)
    saved = json.loads((smoke_run / "metrics.json").read_text())
    for section in ("dataset", "random_se3", "reference"):
        for k, v in saved[section].items():
            assert metrics[section][k] == pytest.approx(v, rel=1e-6, abs=1e-7), (section, k)
    assert (tmp_path / "eval" / "metrics.json").is_file()


def _weights(run: Path) -> dict:
    return load_file(str(run / "checkpoint" / "model.safetensors"))


def _max_difference(a: dict, b: dict) -> float:
    assert a.keys() == b.keys()
    return max(float((a[k] - b[k]).abs().max()) for k in a if a[k].numel())


class _CrashAt:
    """Makes the task's training loss raise ``exc`` at one step (a killed or interrupted run)."""

    def __init__(self, monkeypatch, step: int, exc: type):
        import equiperceiver.tasks.registry as registry

        spec = registry.load_task(ROOT / TASK)
        module = sys.modules[spec.build.__module__]
        original = module.StereoDepthTask.training_loss

        def wrapped(task_self, model, batch, *, step):
            if step == self.step:
                raise self.exc("simulated")
            return original(task_self, model, batch, step=step)

        self.step, self.exc = step, exc
        monkeypatch.setattr(module.StereoDepthTask, "training_loss", wrapped)


@pytest.mark.parametrize("how", ["crash", "ctrl_c"])
def test_resume_continues_from_the_saved_step(tmp_path, monkeypatch, how):
    overrides = ["train.steps=4", "train.checkpoint_every=2"]
    full = run_task(
        ROOT / TASK, preset="smoke", overrides=overrides, out_dir=tmp_path / "full", progress=False
    )
    with monkeypatch.context() as m:
        _CrashAt(m, 2, RuntimeError if how == "crash" else KeyboardInterrupt)
        if how == "crash":
            with pytest.raises(RuntimeError, match="simulated"):
                run_task(
                    ROOT / TASK, preset="smoke", overrides=overrides, out_dir=tmp_path / "cut", progress=False
                )
        else:
            run_task(
                ROOT / TASK, preset="smoke", overrides=overrides, out_dir=tmp_path / "cut", progress=False
            )
            assert json.loads((tmp_path / "cut" / "metrics.json").read_text())["interrupted"] is True
    assert load_trainer_state(tmp_path / "cut" / "checkpoint")["step"] == 2
    resumed = run_task(ROOT / TASK, out_dir=tmp_path / "cut", resume=True, progress=False)
    assert load_trainer_state(resumed / "checkpoint")["step"] == 4
    worst = _max_difference(_weights(full), _weights(resumed))
    assert worst <= 1e-6, f"resumed run differs from the uninterrupted one by {worst}"


def test_ddp_two_cpu_processes_match_single_process(tmp_path):
    overrides = ["train.steps=3", "train.batch_size=2", "train.checkpoint_every=0"]
    single = run_task(
        ROOT / TASK, preset="smoke", overrides=overrides, out_dir=tmp_path / "single", progress=False
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node",
        "2",
        "-m",
        "equiperceiver.cli",
        "run",
        str(ROOT / TASK),
        "--preset",
        "smoke",
        "--out",
        str(tmp_path / "ddp"),
        "--quiet",
        *overrides,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=240, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    a, b = _weights(single), _weights(tmp_path / "ddp")
    diff = torch.cat([(a[k] - b[k]).abs().reshape(-1) for k in a])
    # Gradients agree to float rounding (all-reduce vs one batch). AdamW divides each gradient by its
    # own magnitude, so parameters whose gradient is pure rounding noise (e.g. the key bias, to which
    # softmax is blind) can move by up to lr per step in either run; everything else agrees to 1e-6.
    assert float(diff.mean()) <= 1e-7, f"mean weight difference {float(diff.mean()):.3g}"
    assert float((diff > 1e-6).double().mean()) <= 1e-3, (
        f"{int((diff > 1e-6).sum())} of {diff.numel()} weights differ by > 1e-6"
    )
    assert float(diff.max()) <= 2e-4 * 3, "a weight moved more than lr x steps apart: the runs diverged"
    assert json.loads((tmp_path / "ddp" / "metrics.json").read_text())["steps"] == 3


def _write_scannet(root: Path, frames: int = 6) -> None:
    """A tiny ScanNet exported scene: rendered frames along a short camera path (0.15 m apart)."""
    import numpy as np
    from PIL import Image

    from equiperceiver.data.synthetic.camera_sampling import look_at, pinhole_intrinsics
    from equiperceiver.data.synthetic.render import Renderer
    from equiperceiver.data.synthetic.scene import make_scene

    renderer = Renderer(make_scene(seed=3))
    k = pinhole_intrinsics(height=48, width=64, hfov_deg=60.0)
    for sub in ("color", "depth", "pose", "intrinsic"):
        (root / sub).mkdir(parents=True, exist_ok=True)
    k_opencv = np.eye(4)
    k_opencv[:3, :3] = k
    k_opencv[:2, 2] -= 0.5  # ScanNet files: pixel centres at integers
    np.savetxt(root / "intrinsic" / "intrinsic_color.txt", k_opencv)
    for i in range(frames):
        eye = np.array([1.0 + 0.15 * i, 1.0, 1.4])
        cam_from_world = look_at(eye, np.array([2.5, 2.5, 0.8]))
        r = renderer.render(intrinsics=k, cam_from_world=cam_from_world, height=48, width=64)
        Image.fromarray((r.rgb * 255).round().astype(np.uint8)).save(root / "color" / f"{i}.jpg", quality=95)
        Image.fromarray(np.round(r.depth * 1000).astype(np.uint16)).save(root / "depth" / f"{i}.png")
        np.savetxt(root / "pose" / f"{i}.txt", np.linalg.inv(cam_from_world))


def test_eval_checkpoint_on_a_scannet_folder(smoke_run, tmp_path):
    _write_scannet(tmp_path / "scannet")
    metrics = evaluate_checkpoint(
        smoke_run, source=f"scannet:{tmp_path / 'scannet'}", out_dir=tmp_path / "eval", progress=False
    )
    assert metrics["data"].startswith("scannet:") and metrics["num_images"] >= 2
    # the reference is the training-median constant on these frames' GT: recomputed here from the pairs
    from accuracy_bars import constant_depth, mean_image_metric

    from equiperceiver.train.trained import load_trained

    trained = load_trained(smoke_run)
    pairs = trained.task.build_dataset("eval", source=f"scannet:{tmp_path / 'scannet'}")
    views = [pairs[i]["views"] for i in range(len(pairs))]
    gt = torch.stack([v.depth for v in views])
    valid = torch.stack([v.mask if v.mask is not None else v.depth > 0 for v in views])
    assert metrics["num_images"] == gt.shape[0] * gt.shape[1]
    constant = constant_depth(gt, trained.saved["train_statistics"]["median_depth"])
    assert metrics["reference"]["abs_rel"] == pytest.approx(mean_image_metric(constant, gt, valid), rel=1e-6)
    assert math.isfinite(metrics["dataset"]["abs_rel"]) and metrics["dataset"]["abs_rel"] > 0


def test_bf16_autocast_training_runs(tmp_path):
    out = run_task(
        ROOT / TASK, preset="smoke", overrides=["train.bf16=true"], out_dir=tmp_path / "bf16", progress=False
    )
    metrics = json.loads((out / "metrics.json").read_text())
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(out / "tb"))
    events.Reload()
    first = events.Scalars("train/loss")[0]  # step 1's loss (logged at step 1, then every log_every)
    assert metrics["steps"] == 3 and first.step == 1 and math.isfinite(metrics["final_loss"])
    # no blow-up in bf16: measured 2.83 after 3.16 at step 1 (0.90x; each step has another batch)
    assert metrics["final_loss"] < 1.2 * first.value, (first.value, metrics["final_loss"])
    # evaluation runs in float32: EPIO stays invariant
    assert abs(metrics["dataset"]["abs_rel"] - metrics["random_se3"]["abs_rel"]) <= 1e-4


def test_eval_checkpoint_on_a_fisheye_colmap_model_with_depth(smoke_run, tmp_path):
    """GT depth files beside the images of a fisheye (OPENCV_FISHEYE) model are undistorted with the images:
    the sparse points (fisheye pixel coordinates) then measure the model's true scale (metres) against
    them."""
    import numpy as np
    import pycolmap
    from data_helpers import write_camera_capture

    from equiperceiver.data.synthetic.camera_sampling import sample_camera_set
    from equiperceiver.data.synthetic.render import Renderer
    from equiperceiver.data.synthetic.scene import make_scene
    from equiperceiver.reconstruct.synthetic import CAPTURE_CAMERAS

    renderer = Renderer(make_scene(seed=3))
    w, h, f = 128, 96, 80.0
    k = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1.0]])
    cams = sample_camera_set(
        renderer,
        intrinsics=k,
        height=h,
        width=w,
        num_extra=2,
        config=CAPTURE_CAMERAS,
        rng=np.random.default_rng(3),
    )
    fisheye = pycolmap.Camera.create_from_model_name(1, "OPENCV_FISHEYE", f, w, h)
    fisheye.params = [f, f, w / 2, h / 2, 0.05, 0.01, 0.0, 0.0]
    scene = write_camera_capture(
        tmp_path / "scene", fisheye, renderer=renderer, cam_from_world=np.stack(cams.cam_from_world)
    )
    metrics = evaluate_checkpoint(
        smoke_run, source=f"colmap:{scene['model_dir']}", out_dir=tmp_path / "eval", progress=False
    )
    assert metrics["num_images"] >= 4 and metrics["colmap_scale"]["method"] == "sparse points vs GT depth"
    assert metrics["colmap_scale"]["metres_per_unit"] == pytest.approx(1.0, rel=0.01)
    assert 0.0 < metrics["dataset"]["abs_rel_median_scaled"] < 2.0


def test_eval_checkpoint_on_a_colmap_model_with_depth(smoke_run, tmp_path):
    """A rendered capture, registered by SfM; GT depth files beside the images; pairs by co-visibility."""
    from equiperceiver.data.colmap import SfmOptions, run_sfm
    from equiperceiver.reconstruct.synthetic import write_synthetic_capture

    capture = write_synthetic_capture(tmp_path / "scene", num_views=6, height=120, width=160)
    # known pinhole intrinsics: an estimated radial distortion would be undistorted to another image size
    # (e.g. 161x119), which the 160x120 GT depth files then do not fit
    k = capture.intrinsics
    options = SfmOptions(
        camera_model="PINHOLE", camera_params=[float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])]
    )
    sfm = run_sfm(capture.image_dir, tmp_path / "scene" / "colmap", options=options, progress=False)
    metrics = evaluate_checkpoint(
        smoke_run, source=f"colmap:{sfm.model_dirs[0]}", out_dir=tmp_path / "eval", progress=False
    )
    assert metrics["num_images"] >= 4
    # SfM units are not metres, so the median-scaled metrics are the meaningful ones here
    assert 0.0 < metrics["dataset"]["abs_rel_median_scaled"] < 2.0


def test_quiet_run_shows_no_progress_bar(tmp_path, capfd):
    """``run --quiet`` and ``eval --quiet``: no bar of the data rendering (the render cache is emptied so
    it runs), training or evaluation."""
    from equiperceiver.cli import main
    from equiperceiver.tasks.toolkit import camera_sets

    camera_sets._rendered.cache_clear()
    capfd.readouterr()
    assert (
        main(["run", str(ROOT / TASK), "--preset", "smoke", "--out", str(tmp_path / "run"), "--quiet"]) == 0
    )
    err = capfd.readouterr().err
    assert "render" not in err and "it/s" not in err and "%|" not in err, err
    camera_sets._rendered.cache_clear()
    assert main(["eval", str(tmp_path / "run"), "--quiet"]) == 0
    err = capfd.readouterr().err
    assert "render" not in err and "it/s" not in err and "%|" not in err, err
