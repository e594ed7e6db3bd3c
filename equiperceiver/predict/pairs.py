"""Which views predict together: partners by pose (no sparse points) or by co-visibility, and ``--pairs``
files.

Both go through :func:`equiperceiver.scenes.selection.select_partners`. Without sparse points every
partner is a pose partner: the nearest camera centres among cameras whose optical axes differ by less than
60 degrees (views that likely overlap), then the others.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from equiperceiver.errors import DataError
from equiperceiver.files import read_text_lines
from equiperceiver.scenes.selection import Partners, select_partners

DEFAULT_PARTNERS = 2  # partner views per view when pairs are chosen automatically


def centres_and_axes(cam_from_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera centres ``(V, 3)`` and unit optical axes ``(V, 3)`` in the world frame of
    ``cam_from_world (V, 4, 4)``."""
    centres = np.stack([-p[:3, :3].T @ p[:3, 3] for p in cam_from_world])
    axes = np.stack([p[2, :3] for p in cam_from_world])  # optical axis = third row of R_cw
    return centres, axes


def partners_by_pose(cam_from_world: np.ndarray, *, num: int) -> Partners:
    """Up to ``num`` partners per view by pose alone; ValueError naming a view whose camera shares every
    centre."""
    centres, axes = centres_and_axes(np.asarray(cam_from_world, dtype=np.float64))
    v = len(centres)
    found = select_partners(centres, axes, [np.zeros(0, np.int64)] * v, np.zeros((0, 3)), num=num)
    for i, row in enumerate(found.partners):
        if not row:
            raise ValueError(
                f"world_from_cam[{i}]: every other camera has the same centre (no baseline for stereo)"
            )
    return found


def partners_by_covisibility(
    cam_from_world: np.ndarray, points: np.ndarray, observations: list, *, num: int
) -> Partners:
    """Partners as ``reconstruct`` picks them: shared sparse points weighted by triangulation angle, then
    pose."""
    centres, axes = centres_and_axes(np.asarray(cam_from_world, dtype=np.float64))
    return select_partners(centres, axes, [o[0] for o in observations], points, num=num)


def read_pairs_file(path: str | Path, names: list[str]) -> list[tuple[int, int]]:
    """``name_a name_b`` per line (blank lines and ``#`` comments skipped) -> view index pairs ``i < j``.

    DataError naming the file and line for an unknown name, a pair of one view, or a line that is not two
    names; and naming the views that are in no pair.
    """
    path = Path(path)
    index = {n: i for i, n in enumerate(names)}
    pairs = set()
    for number, line in enumerate(read_text_lines(path, "pairs file"), start=1):
        words = line.split("#", 1)[0].split()
        if not words:
            continue
        if len(words) != 2:
            raise DataError(
                path, f"line {number}: expected two image names 'name_a name_b', got {len(words)} words"
            )
        unknown = [w for w in words if w not in index]
        if unknown:
            raise DataError(
                path,
                f"line {number}: unknown image {unknown[0]!r} (known: {', '.join(names[:6])}"
                f"{', ...' if len(names) > 6 else ''})",
            )
        i, j = index[words[0]], index[words[1]]
        if i == j:
            raise DataError(path, f"line {number}: a pair needs two different images, got {words[0]!r} twice")
        pairs.add((min(i, j), max(i, j)))
    covered = {i for p in pairs for i in p}
    missing = [n for i, n in enumerate(names) if i not in covered]
    if missing:
        raise DataError(
            path,
            f"images in no pair: {', '.join(missing[:6])}{', ...' if len(missing) > 6 else ''} "
            "(every image needs a partner)",
        )
    return sorted(pairs)


def partners_of(pairs: list[tuple[int, int]], num_views: int) -> list[list[int]]:
    """Per view, the views it is paired with."""
    out: list[list[int]] = [[] for _ in range(num_views)]
    for i, j in pairs:
        out[i].append(j)
        out[j].append(i)
    return out
