"""Batching: ``collate_views`` stacks per-sample :class:`Views` (or dicts holding them) along a new batch
dim."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch.utils.data import default_collate

from equiperceiver.containers import Views

_TENSOR_FIELDS = ("images", "intrinsics", "cam_from_world", "depth", "mask", "normals")


def collate_views(samples: Sequence[Views | Mapping[str, Any]]) -> Views | dict[str, Any]:
    """Stack ``B`` samples into one batch; usable as ``DataLoader(..., collate_fn=collate_views)``.

    * ``Views`` with ``images (V, 3, H, W)`` each -> ``Views`` with ``images (B, V, 3, H, W)`` (every
      field gains the leading ``B``; ``names`` becomes ``B`` lists of ``V`` names).
    * dicts -> a dict with the same keys: ``Views`` values collated as above, everything else by
      ``torch.utils.data.default_collate``.

    All samples must agree on ``V``, ``H x W`` and on which optional fields they carry (a
    ``ValueError`` says which sample differs): pad or resize before batching.
    """
    if not samples:
        raise ValueError("collate_views: got an empty batch")
    first = samples[0]
    if isinstance(first, Views):
        return _stack_views(list(samples))
    if isinstance(first, Mapping):
        out = {}
        for key in first:
            values = [s[key] for s in samples]
            out[key] = _stack_views(values) if isinstance(values[0], Views) else default_collate(values)
        return out
    raise TypeError(f"collate_views: expected Views or dicts of them, got {type(first).__name__}")


def _stack_views(samples: list[Views]) -> Views:
    ref = samples[0]
    if ref.images.dim() != 4:
        raise ValueError(
            f"collate_views: expected unbatched Views (V, 3, H, W), got images {tuple(ref.images.shape)}"
        )
    fields: dict[str, Any] = {}
    for name in _TENSOR_FIELDS:
        values = [getattr(s, name) for s in samples]
        present = [v is not None for v in values]
        if any(present) and not all(present):
            raise ValueError(
                f"collate_views: sample {present.index(not present[0])} {'lacks' if present[0] else 'has'} "
                f"{name} unlike sample 0"
            )
        if not present[0]:
            fields[name] = None
            continue
        for i, v in enumerate(values):
            if v.shape != values[0].shape:
                raise ValueError(
                    f"collate_views: sample {i} has {name} {tuple(v.shape)}, sample 0 has "
                    f"{tuple(values[0].shape)}"
                )
        fields[name] = torch.stack(values)
    names = [s.names for s in samples]
    fields["names"] = None if any(n is None for n in names) else [list(n) for n in names]
    return Views(**fields)
