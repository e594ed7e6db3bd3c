"""How many intra-op threads a training process uses (``train.threads``; 0 = choose from the load)."""

from __future__ import annotations

import os
import time

import torch

PROC_STAT = "/proc/stat"
#: seconds between the two reads of /proc/stat
SAMPLE_SECONDS = 0.2


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def auto_threads(cores: int, load: float, *, own_threads: int = 0, ranks: int = 1) -> int:
    """Threads per rank that fit the cores other processes leave free (at least 1).

    ``load`` is how many cores other processes keep busy (:func:`busy_cores`; the 1-minute load average
    where /proc/stat cannot be read), ``own_threads`` this process's share of it. Intra-op threads that
    share a core with another busy process stall each other at every kernel's barrier (on 2 cores beside
    one busy process a training step went from 0.15 s to 7.5 s with 2 threads), so a busy core is given up
    rather than shared.
    """
    others = max(0.0, load - own_threads)
    free = cores - int(others + 0.5)
    return max(1, free // max(ranks, 1))


def _cpu_times(usable: set[int]) -> dict[int, tuple[int, int]] | None:
    """``{cpu: (busy, total)}`` jiffies of the usable cores from /proc/stat, or None if it cannot be read."""
    try:
        with open(PROC_STAT) as f:
            lines = f.readlines()
    except OSError:
        return None
    times = {}
    for line in lines:
        name, *fields = line.split() or [""]
        if not name.startswith("cpu") or not name[3:].isdigit() or int(name[3:]) not in usable:
            continue  # the total line, other counters, cores this process may not use
        # user nice system idle iowait irq softirq steal (guest time is counted in user already)
        values = [int(v) for v in fields[:8] if v.isdigit()]
        if len(values) >= 4:
            idle = values[3] + (values[4] if len(values) > 4 else 0)
            times[int(name[3:])] = (sum(values) - idle, sum(values))
    return times or None


def busy_cores() -> float | None:
    """How many of this process's usable cores are busy now: two reads of /proc/stat ``SAMPLE_SECONDS``
    apart (this process sleeps between them, so it counts nothing of its own). None without /proc/stat.

    Unlike the load average, a job that ended seconds ago is not counted."""
    try:
        usable = set(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return None
    first = _cpu_times(usable)
    if first is None:
        return None
    time.sleep(SAMPLE_SECONDS)
    second = _cpu_times(usable)
    if second is None:
        return None
    busy = 0.0
    for cpu, (busy_1, total_1) in second.items():
        busy_0, total_0 = first.get(cpu, (busy_1, total_1))
        if total_1 > total_0:
            busy += min(1.0, max(0.0, (busy_1 - busy_0) / (total_1 - total_0)))
    return busy


def _load_average() -> float:
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):  # not available on this platform
        return 0.0


def choose_threads(requested: int) -> int:
    """``requested > 0``: exactly that; 0: :func:`auto_threads` (an explicit ``OMP_NUM_THREADS`` wins)."""
    if requested < 0:
        raise ValueError(f"train.threads: expected >= 0 (0 = auto), got {requested}")
    if requested:
        return requested
    if os.environ.get("OMP_NUM_THREADS"):
        return torch.get_num_threads()
    ranks = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
    busy = busy_cores()
    return auto_threads(available_cores(), _load_average() if busy is None else busy, ranks=ranks)


def apply_threads(requested: int) -> int:
    """Set torch's intra-op thread count per :func:`choose_threads`; returns it."""
    threads = choose_threads(requested)
    if threads != torch.get_num_threads():
        torch.set_num_threads(threads)
    return threads
