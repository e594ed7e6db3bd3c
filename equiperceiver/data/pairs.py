"""Stereo pairs from a recording: by frame gap, by pose distance, or from a pair-list file; and a pair
Dataset.

Pair-list file format (one pair per line, ``#`` starts a comment, fields split by whitespace)::

    # [scene] first second
    scene0000_00 000120 000140
    scene0000_00 000300 000320
    000500 000520            # without a scene column when the list covers one recording

Frames are named as their loader names them (file stems for ScanNet and the synthetic layout,
``%.6f`` timestamps for TUM, image names for COLMAP).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from torch.utils.data import Dataset

from equiperceiver.containers import Views
from equiperceiver.data.errors import OnBadFrame, SkippedFrame, check_on_bad_frame, report_skipped
from equiperceiver.errors import DataError
from equiperceiver.files import read_text_lines


class ViewSource(Protocol):
    """What pair sampling needs from a recording (an :class:`~equiperceiver.data.rgbd.RGBDSequence`,
    a :class:`~equiperceiver.data.synthetic.scene_folder.SyntheticSceneFolder`, a :class:`ViewsSource`)."""

    names: list[str]
    cam_from_world: np.ndarray  # (N, 4, 4)

    def __len__(self) -> int: ...

    def load_views(self, indices) -> Views: ...


class ViewsSource:
    """Views already in memory (e.g. a COLMAP scene's) seen as a :class:`ViewSource`."""

    def __init__(self, views: Views):
        if views.images.dim() != 4:
            raise ValueError(
                f"ViewsSource: expected unbatched views (V, 3, H, W), got {tuple(views.images.shape)}"
            )
        self.views = views
        self.names = (
            list(views.names) if views.names is not None else [str(i) for i in range(views.num_views)]
        )
        self.cam_from_world = views.cam_from_world.double().numpy()

    def __len__(self) -> int:
        return self.views.num_views

    def load_views(self, indices) -> Views:
        return self.views.select(list(indices))


# --- sampling -----------------------------------------------------------------------------------
def pairs_by_frame_gap(num_frames: int, *, gap: int, stride: int = 1) -> list[tuple[int, int]]:
    """``(i, i + gap)`` for ``i = 0, stride, 2*stride, ...`` (the DeMoN / ScanNet-style "every k-th frame"
    pairs)."""
    if gap < 1 or stride < 1:
        raise ValueError(f"gap and stride must be >= 1, got gap={gap}, stride={stride}")
    return [(i, i + gap) for i in range(0, num_frames - gap, stride)]


def pairs_by_pose_distance(
    cam_from_world: np.ndarray,
    *,
    translation_range: tuple[float, float] = (0.1, 0.6),
    rotation_range_deg: tuple[float, float] = (0.0, 30.0),
    max_frame_gap: int | None = None,
    max_pairs_per_frame: int | None = None,
) -> list[tuple[int, int]]:
    """Pairs ``(i, j)``, ``i < j``, whose camera centres are ``translation_range`` apart (pose units, e.g.
    metres) and whose orientations differ by an angle in ``rotation_range_deg``.

    Args:
        cam_from_world: ``(N, 4, 4)``.
        max_frame_gap: only consider ``j - i <= max_frame_gap`` (faster on long recordings).
        max_pairs_per_frame: keep at most this many partners per ``i`` (the nearest in frame order).
    """
    poses = np.asarray(cam_from_world, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise ValueError(f"cam_from_world: expected (N, 4, 4), got {poses.shape}")
    rotations = poses[:, :3, :3]
    centres = -np.einsum("nji,nj->ni", rotations, poses[:, :3, 3])  # -R^T t
    t_lo, t_hi = translation_range
    r_lo, r_hi = np.radians(rotation_range_deg[0]), np.radians(rotation_range_deg[1])
    n = len(poses)
    pairs = []
    for i in range(n - 1):
        stop = n if max_frame_gap is None else min(n, i + max_frame_gap + 1)
        j = np.arange(i + 1, stop)
        distance = np.linalg.norm(centres[j] - centres[i], axis=1)
        # angle of R_j R_i^T from its trace
        trace = np.einsum("nab,ab->n", rotations[j], rotations[i])
        angle = np.arccos(np.clip((trace - 1) / 2, -1.0, 1.0))
        keep = j[(distance >= t_lo) & (distance <= t_hi) & (angle >= r_lo) & (angle <= r_hi)]
        if max_pairs_per_frame is not None:
            keep = keep[:max_pairs_per_frame]
        pairs.extend((i, int(k)) for k in keep)
    return pairs


# --- pair-list files ----------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class PairEntry:
    """One line of a pair-list file."""

    scene: str | None
    first: str
    second: str
    line: int


def read_pair_list(path: str | Path) -> list[PairEntry]:
    """Parse a pair-list file (format in the module docstring); :class:`DataError` names the file and line."""
    path = Path(path)
    lines = read_text_lines(path, "pair list")
    entries = []
    for number, line in enumerate(lines, start=1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) == 2:
            entries.append(PairEntry(scene=None, first=fields[0], second=fields[1], line=number))
        elif len(fields) == 3:
            entries.append(PairEntry(scene=fields[0], first=fields[1], second=fields[2], line=number))
        else:
            raise DataError(
                path,
                f"line {number}: expected 'first second' or 'scene first second', got {len(fields)} fields",
            )
    if not entries:
        raise DataError(path, "the pair list holds no pairs")
    return entries


@dataclass(frozen=True, kw_only=True)
class ScenePair:
    """A pair of frame indices within one named recording."""

    scene: str
    first: int
    second: int


def resolve_pairs(
    entries: Sequence[PairEntry],
    sources: Mapping[str, ViewSource],
    *,
    path: str | Path,
    on_bad_frame: OnBadFrame = "raise",
) -> tuple[list[ScenePair], list[SkippedFrame]]:
    """Turn pair-list entries into :class:`ScenePair` indices.

    An entry without a scene column needs exactly one source. A scene or frame that is not there
    (e.g. a frame its loader skipped) raises a :class:`DataError`, or with ``on_bad_frame="skip"``
    drops the pair and reports it.
    """
    check_on_bad_frame(on_bad_frame)
    lookup = {scene: {name: i for i, name in enumerate(src.names)} for scene, src in sources.items()}
    pairs, skipped = [], []
    for entry in entries:
        try:
            scene = entry.scene
            if scene is None:
                if len(sources) != 1:
                    raise DataError(
                        path, f"line {entry.line}: no scene column, but {len(sources)} recordings were given"
                    )
                scene = next(iter(sources))
            if scene not in lookup:
                raise DataError(path, f"line {entry.line}: unknown scene {scene!r}")
            missing = [n for n in (entry.first, entry.second) if n not in lookup[scene]]
            if missing:
                raise DataError(
                    path,
                    f"line {entry.line}: scene {scene!r} has no frame {missing[0]!r} (missing or skipped)",
                )
            pairs.append(
                ScenePair(scene=scene, first=lookup[scene][entry.first], second=lookup[scene][entry.second])
            )
        except DataError as exc:
            if on_bad_frame == "raise":
                raise
            skipped.append(SkippedFrame(name=f"line {entry.line}", reason=str(exc)))
    report_skipped(path, skipped, len(entries), what="pairs")
    return pairs, skipped


# --- dataset ------------------------------------------------------------------------------------
class PairDataset(Dataset):
    """Item ``k`` is pair ``pairs[k]`` as :class:`Views` of 2 views (``first``, ``second``) read from its
    source."""

    def __init__(self, *, sources: Mapping[str, ViewSource], pairs: Sequence[ScenePair]):
        for pair in pairs:
            if pair.scene not in sources:
                raise ValueError(f"PairDataset: pair {pair} names an unknown scene")
            n = len(sources[pair.scene])
            if not (0 <= pair.first < n and 0 <= pair.second < n):
                raise ValueError(f"PairDataset: pair {pair} is out of range for {n} frames")
        self.sources, self.pairs = dict(sources), list(pairs)
        self.skipped: list[SkippedFrame] = []

    @classmethod
    def from_source(
        cls, source: ViewSource, pairs: Sequence[tuple[int, int]], *, scene: str = "scene"
    ) -> PairDataset:
        return cls(
            sources={scene: source}, pairs=[ScenePair(scene=scene, first=i, second=j) for i, j in pairs]
        )

    @classmethod
    def from_pair_list(
        cls, path: str | Path, sources: Mapping[str, ViewSource], *, on_bad_frame: OnBadFrame = "raise"
    ) -> PairDataset:
        pairs, skipped = resolve_pairs(read_pair_list(path), sources, path=path, on_bad_frame=on_bad_frame)
        dataset = cls(sources=sources, pairs=pairs)
        dataset.skipped = skipped
        return dataset

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, index: int) -> Views:
        pair = self.pairs[index]
        return self.sources[pair.scene].load_views([pair.first, pair.second])
