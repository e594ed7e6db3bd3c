"""How many intra-op threads a training process uses (``train.threads``; 0 = choose from the load)."""

from __future__ import annotations

import os

import torch


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def auto_threads(cores: int, load: float, *, own_threads: int = 0, ranks: int = 1) -> int:
    """Threads per rank that fit the cores other processes leave free (at least 1).

    ``load`` is the 1-minute load average, ``own_threads`` this process's share of it. Intra-op
    threads that share a core with another busy process stall each other at every kernel's barrier
    (on 2 cores beside one busy process a training step went from 0.15 s to 7.5 s with 2 threads),
    so a busy core is given up rather than shared.
    """
    others = max(0.0, load - own_threads)
    free = cores - int(others + 0.5)
    return max(1, free // max(ranks, 1))


def choose_threads(requested: int) -> int:
    """``requested > 0``: exactly that; 0: :func:`auto_threads` (an explicit ``OMP_NUM_THREADS`` wins)."""
    if requested < 0:
        raise ValueError(f"train.threads: expected >= 0 (0 = auto), got {requested}")
    if requested:
        return requested
    if os.environ.get("OMP_NUM_THREADS"):
        return torch.get_num_threads()
    ranks = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
    return auto_threads(available_cores(), os.getloadavg()[0], ranks=ranks)


def apply_threads(requested: int) -> int:
    """Set torch's intra-op thread count per :func:`choose_threads`; returns it."""
    threads = choose_threads(requested)
    if threads != torch.get_num_threads():
        torch.set_num_threads(threads)
    return threads
