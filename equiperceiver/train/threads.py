"""How many intra-op threads a training process uses (``train.threads``; 0 = choose from the load).

The load is what other processes use now (a short sample of ``/proc/stat``, less this process's own CPU
time), not the 1-minute load average, which still counts a job that ended seconds ago. A resumed run keeps
the count its first part chose (saved with the checkpoint), so it reproduces the uninterrupted run.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import torch

SAMPLE_SECONDS = 0.25


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _cpu_ticks() -> tuple[int, int, int]:
    """``(busy, total)`` clock ticks of all CPUs since boot (``/proc/stat``), and this process's busy ticks
    (``/proc/self/stat``: user and system time of all its threads)."""
    fields = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle + iowait
    total = sum(fields[:8])  # guest time is already in user time
    own = Path("/proc/self/stat").read_text().rpartition(")")[2].split()
    return total - idle, total, int(own[11]) + int(own[12])  # utime, stime (fields 14 and 15)


def busy_cores(seconds: float = SAMPLE_SECONDS) -> float:
    """How many cores other processes keep busy, measured over ``seconds`` (this process's own threads, e.g.
    OpenMP workers still spinning after a kernel, are not counted); the 1-minute load average where
    ``/proc`` is not there."""
    try:
        busy0, total0, own0 = _cpu_ticks()
        time.sleep(seconds)
        busy1, total1, own1 = _cpu_ticks()
    except (OSError, ValueError, IndexError):
        return os.getloadavg()[0]
    elapsed = total1 - total0
    if elapsed <= 0:
        return 0.0
    cores = os.cpu_count() or 1
    return max(0.0, (busy1 - busy0) - (own1 - own0)) / elapsed * cores


def auto_threads(cores: int, load: float, *, own_threads: int = 0, ranks: int = 1) -> int:
    """Threads per rank that fit the cores other processes leave free (at least 1).

    ``load`` is the number of busy cores (:func:`busy_cores`, or a load average), ``own_threads`` this
    process's share of it. Intra-op
    threads that share a core with another busy process stall each other at every kernel's barrier
    (on 2 cores beside one busy process a training step went from 0.15 s to 7.5 s with 2 threads),
    so a busy core is given up rather than shared.
    """
    others = max(0.0, load - own_threads)
    free = cores - int(others + 0.5)
    return max(1, free // max(ranks, 1))


def choose_threads(requested: int, *, saved: int | None = None) -> int:
    """``requested > 0``: exactly that; 0: an explicit ``OMP_NUM_THREADS``, else ``saved`` (the count a
    resumed run chose when it started), else :func:`auto_threads` of the cores busy now."""
    if requested < 0:
        raise ValueError(f"train.threads: expected >= 0 (0 = auto), got {requested}")
    if requested:
        return requested
    if os.environ.get("OMP_NUM_THREADS"):
        return torch.get_num_threads()
    if saved:
        return int(saved)
    ranks = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
    return auto_threads(available_cores(), busy_cores(), ranks=ranks)


def apply_threads(requested: int, *, saved: int | None = None) -> int:
    """Set torch's intra-op thread count per :func:`choose_threads`; returns it."""
    threads = choose_threads(requested, saved=saved)
    if threads != torch.get_num_threads():
        torch.set_num_threads(threads)
    return threads
