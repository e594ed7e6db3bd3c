"""Whether progress bars are shown. A command's ``--quiet`` turns off every bar made below it, those of task
plugins' data caches included (a task's ``build_dataset`` takes no ``progress`` argument)."""

from __future__ import annotations

import functools
from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

_SHOWN: ContextVar[bool] = ContextVar("equiperceiver_progress_bars", default=True)


def bars_shown(progress: bool = True) -> bool:
    """``progress``, unless an enclosing :func:`progress_bars` block turned bars off."""
    return progress and _SHOWN.get()


@contextmanager
def progress_bars(shown: bool) -> Iterator[None]:
    """Within the block, bars are shown only if ``shown`` (and every enclosing block shows them)."""
    token = _SHOWN.set(bool(shown) and _SHOWN.get())
    try:
        yield
    finally:
        _SHOWN.reset(token)


def honours_progress(fn):
    """Run ``fn``, which takes a keyword ``progress`` (default True), inside ``progress_bars(progress)``."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with progress_bars(kwargs.get("progress", True)):
            return fn(*args, **kwargs)

    return wrapper
