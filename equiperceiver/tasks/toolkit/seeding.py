"""Per-sample random generators for task plugins, so a batch's randomness depends only on its keys."""

from __future__ import annotations

import numpy as np
import torch


def keyed_generator(*keys: int) -> torch.Generator:
    """A ``torch.Generator`` seeded from integer keys, e.g. ``(step, sample_index)``: the same keys give the
    same stream in every process, epoch and resumed run."""
    seed = int(np.random.SeedSequence([int(k) for k in keys]).generate_state(1)[0])
    return torch.Generator().manual_seed(seed)
