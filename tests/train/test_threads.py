"""train.threads: explicit counts are used as given; auto leaves cores busy with other load alone."""

import pytest
import torch

from equiperceiver.train.config import TrainConfig
from equiperceiver.train.threads import apply_threads, auto_threads, choose_threads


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
        assert 1 <= choose_threads(0) <= torch.get_num_threads() + 64
    finally:
        torch.set_num_threads(previous)


def test_negative_threads_is_a_config_error():
    with pytest.raises(ValueError, match="train.threads"):
        TrainConfig(threads=-1)
    with pytest.raises(ValueError, match="train.threads"):
        choose_threads(-2)


def _stat(busy: list[int], idle: list[int]) -> str:
    """A /proc/stat with one line per core: ``busy`` user jiffies and ``idle`` idle jiffies each."""
    lines = [f"cpu  {sum(busy)} 0 0 {sum(idle)} 0 0 0 0 0 0"]
    lines += [f"cpu{i} {b} 0 0 {d} 0 0 0 0 0 0" for i, (b, d) in enumerate(zip(busy, idle))]
    return "\n".join(lines + ["intr 0", "ctxt 0"]) + "\n"


@pytest.mark.parametrize("busy_now, expected", [([0, 0, 0, 0], 4), ([100, 100, 0, 0], 2)])
def test_auto_counts_the_cores_busy_now_not_the_load_average(tmp_path, monkeypatch, busy_now, expected):
    """A finished job still in the 1-minute load average does not cost threads: two samples of /proc/stat
    tell how busy the cores are now."""
    import os
    import time

    import equiperceiver.train.threads as threads

    stat = tmp_path / "stat"
    stat.write_text(_stat([1000] * 4, [5000] * 4))
    # the second read comes after the sleep between samples: 100 jiffies later
    later = _stat([1000 + b for b in busy_now], [5000 + 100 - b for b in busy_now])
    monkeypatch.setattr(threads, "PROC_STAT", str(stat), raising=False)
    monkeypatch.setattr(time, "sleep", lambda seconds: stat.write_text(later))
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    monkeypatch.setattr(os, "getloadavg", lambda: (4.0, 4.0, 4.0))  # the job that just ended
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delenv("LOCAL_WORLD_SIZE", raising=False)
    assert choose_threads(0) == expected


def test_auto_falls_back_to_the_load_average_without_proc_stat(tmp_path, monkeypatch):
    import os

    import equiperceiver.train.threads as threads

    monkeypatch.setattr(threads, "PROC_STAT", str(tmp_path / "missing"), raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    monkeypatch.setattr(os, "getloadavg", lambda: (3.0, 3.0, 3.0))
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delenv("LOCAL_WORLD_SIZE", raising=False)
    assert choose_threads(0) == 1
