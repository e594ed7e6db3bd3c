"""train.threads: explicit counts are used as given; auto leaves cores busy with other load alone, counts
the load of now (not a job that just ended, not this process's own threads), and a resumed run keeps the
count it started with."""

import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from equiperceiver.train import threads as threads_module
from equiperceiver.train.checkpoint import load_trainer_state
from equiperceiver.train.config import TrainConfig
from equiperceiver.train.runner import run_task
from equiperceiver.train.threads import (
    apply_threads,
    auto_threads,
    available_cores,
    busy_cores,
    choose_threads,
)

ROOT = Path(__file__).resolve().parents[2]
SPIN = "import time\nt = time.time()\nwhile time.time() - t < {seconds}: pass\n"


def test_auto_threads_gives_up_busy_cores():
    assert auto_threads(2, 0.1) == 2
    assert auto_threads(2, 1.0) == 1  # one busy process beside us on 2 cores
    assert auto_threads(2, 8.0) == 1  # never below one
    assert auto_threads(16, 3.2) == 13
    assert auto_threads(16, 3.0, own_threads=2) == 15
    assert auto_threads(16, 0.0, ranks=4) == 4


def test_explicit_threads_and_environment(monkeypatch):
    previous = torch.get_num_threads()
    try:
        assert apply_threads(1) == 1 and torch.get_num_threads() == 1
        monkeypatch.setenv("OMP_NUM_THREADS", "1")
        assert choose_threads(0) == torch.get_num_threads()
        monkeypatch.delenv("OMP_NUM_THREADS")
        monkeypatch.setattr(threads_module, "busy_cores", lambda: 0.0)
        assert choose_threads(0) == available_cores()
        monkeypatch.setattr(threads_module, "busy_cores", lambda: 1.0)
        assert choose_threads(0) == max(1, available_cores() - 1)
        assert choose_threads(0, saved=3) == 3  # a resumed auto run
        assert choose_threads(2, saved=3) == 2  # an explicit count wins
    finally:
        torch.set_num_threads(previous)


def test_negative_threads_is_a_config_error():
    with pytest.raises(ValueError, match="train.threads"):
        TrainConfig(threads=-1)
    with pytest.raises(ValueError, match="train.threads"):
        choose_threads(-2)


def test_busy_cores_counts_other_processes_now_not_this_one():
    """A process spinning beside us counts as about one busy core while it runs and nothing once it ended
    (the 1-minute load average would still count it); this process spinning a thread does not count."""
    before = busy_cores(0.5)
    if before > available_cores() - 1.2:
        pytest.skip(f"{before:.1f} of {available_cores()} cores busy with other work: no core to measure on")
    spinner = subprocess.Popen([sys.executable, "-c", SPIN.format(seconds=3)])
    try:
        time.sleep(0.5)  # started
        during = busy_cores(0.5)
    finally:
        spinner.wait(timeout=30)
    after = busy_cores(0.5)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            pass

    own = threading.Thread(target=spin)
    own.start()
    try:
        mine = busy_cores(0.5)
    finally:
        stop.set()
        own.join()
    print(
        f"busy cores: before {before:.2f}, another process spinning {during:.2f}, after {after:.2f}, ", end=""
    )
    print(f"this process spinning {mine:.2f}")
    assert during >= after + 0.6, (during, after)
    assert mine <= after + 0.4, (mine, after)


def test_a_resumed_run_keeps_its_thread_count(tmp_path, monkeypatch):
    """The count an auto run chose is saved with its checkpoint; resumed while other load makes auto choose
    another count, the run takes the saved one (a different count rounds differently)."""
    previous = torch.get_num_threads()
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    try:
        monkeypatch.setattr(threads_module, "busy_cores", lambda: 0.0)
        run = ["train.steps=2", "train.checkpoint_every=1", "eval.random_frames=0"]
        out = run_task(
            ROOT / "tasks/stereo_depth", preset="smoke", overrides=run, out_dir=tmp_path / "a", progress=False
        )
        started = load_trainer_state(out / "checkpoint")["threads"]
        assert started == available_cores()
        monkeypatch.setattr(threads_module, "busy_cores", lambda: 64.0)
        assert choose_threads(0) == 1  # what a fresh auto choice would be now
        torch.set_num_threads(1)
        run_task(
            ROOT / "tasks/stereo_depth", out_dir=out, resume=True, overrides=["train.steps=3"], progress=False
        )
        assert torch.get_num_threads() == started
        assert load_trainer_state(out / "checkpoint")["threads"] == started
    finally:
        torch.set_num_threads(previous)
