"""Bad frames in a loader: raise, or skip them and say so.

Every loader raises :class:`~equiperceiver.errors.DataError` (a ``ValueError``, defined in
:mod:`equiperceiver.errors` and importable from here too) for input it cannot use: missing or
unreadable files, image/depth size mismatches, non-finite or non-rotation poses, non-positive
focal lengths, empty or unregistered COLMAP models, unsupported camera models. The message always
starts with the offending file (or folder) followed by what is wrong, e.g.::

    DataError: /data/scene0000_00/pose/17.txt: pose is not finite (contains inf or nan)

Loaders never drop a frame silently: when asked to skip bad frames (``on_bad_frame="skip"``) or
when a layout leaves frames without data (a TUM frame with no ground-truth pose), they list the
frames in a ``skipped`` attribute and emit one :class:`SkippedFramesWarning` that counts them.
"""

from __future__ import annotations

import logging
import warnings
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from equiperceiver.errors import DataError

__all__ = [
    "DataError",
    "OnBadFrame",
    "SkippedFrame",
    "SkippedFramesWarning",
    "check_on_bad_frame",
    "report_skipped",
]

OnBadFrame = Literal["raise", "skip"]

log = logging.getLogger("equiperceiver.data")


class SkippedFramesWarning(UserWarning):
    """Emitted once per load when a loader left frames out; the loader's ``skipped`` lists them."""


@dataclass(frozen=True, kw_only=True)
class SkippedFrame:
    """One frame a loader left out: its name and why (for bad data, the :class:`DataError` message)."""

    name: str
    reason: str


def check_on_bad_frame(on_bad_frame: str) -> None:
    if on_bad_frame not in ("raise", "skip"):
        raise ValueError(f"on_bad_frame: expected 'raise' or 'skip', got {on_bad_frame!r}")


def report_skipped(
    source: str | Path, skipped: list[SkippedFrame], total: int, *, what: str = "frames"
) -> None:
    """Warn (and log) how many of ``total`` items (``what``) of ``source`` were skipped, grouped by reason."""
    if not skipped:
        return
    # Group by the reason with the file name stripped, so that 300 "pose is not finite" read as one line.
    kinds = Counter(s.reason.rsplit(": ", 1)[-1] for s in skipped)
    summary = "; ".join(f"{n} x {reason}" for reason, n in kinds.most_common(5))
    if len(kinds) > 5:
        summary += f"; and {len(kinds) - 5} other reasons"
    message = f"{source}: skipped {len(skipped)} of {total} {what} ({summary}); see .skipped for each one"
    log.warning(message)
    warnings.warn(message, SkippedFramesWarning, stacklevel=3)
