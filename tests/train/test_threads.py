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
