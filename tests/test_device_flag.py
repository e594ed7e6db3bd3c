"""`--device auto|cpu|cuda` on run, eval and reconstruct: CUDA asked for on a CPU-only torch is one line, exit
2.

torch.cuda is patched to report no device, so the check runs the same on a machine with a GPU.
"""

from __future__ import annotations

import pytest
import torch

from equiperceiver.cli import main


@pytest.fixture
def cpu_only(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)


@pytest.mark.parametrize(
    "argv, key",
    [
        (["run", "stereo_depth", "--preset", "smoke", "--device", "cuda", "--quiet"], "--device"),
        (["run", "stereo_depth", "--preset", "smoke", "train.device=cuda", "--quiet"], "train.device"),
        (
            ["eval", "pretrained:stereo-epio", "--data", "synthetic", "--device", "cuda", "--quiet"],
            "--device",
        ),
        (
            ["reconstruct", "COLMAP_DIR", "--depth-source", "gt", "--device", "cuda", "--no-progress"],
            "--device",
        ),
        (["reconstruct", "COLMAP_DIR", "--device", "cuda:1", "--no-progress"], "--device"),
    ],
    ids=["run", "run-train.device", "eval", "reconstruct-gt", "reconstruct-model"],
)
def test_cuda_without_cuda_is_one_line_exit_2(argv, key, cpu_only, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    argv = [str(tmp_path / "model") if a == "COLMAP_DIR" else a for a in argv]
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        main([*argv, "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert (
        lines[0].startswith(f"equiperceiver {argv[0]}: error: {key}: cuda") and "not available" in lines[0]
    ), lines
    assert not out.exists()


def test_unknown_device_is_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["reconstruct", "x", "--device", "gpu", "--out", "y"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--device: expected auto, cpu, cuda" in err[0], err


def test_auto_is_the_cpu_without_cuda(cpu_only):
    from equiperceiver.train.runner import choose_device

    assert choose_device("auto") == torch.device("cpu")
