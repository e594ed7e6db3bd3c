"""Filling the render cache in worker processes gives the same samples as filling it in order."""

import torch

from equiperceiver.data.cache import CachedDataset
from equiperceiver.data.synthetic.dataset import SyntheticDataset
from equiperceiver.data.synthetic.generate import SynthConfig


def test_parallel_fill_equals_serial_fill():
    def dataset():
        config = SynthConfig(height=24, width=32, num_extra_views=1)
        return SyntheticDataset(config=config, num_scenes=3, sets_per_scene=2, seed=11)

    serial = CachedDataset(dataset()).fill(progress=False)
    parallel = CachedDataset(dataset())
    parallel[1]  # one sample already cached: kept, the rest made by the workers
    parallel.fill(progress=False, workers=2, chunk=2)
    assert len(parallel._items) == len(serial) == 6
    for i in range(len(serial)):
        a, b = serial[i], parallel[i]
        for field in ("images", "intrinsics", "cam_from_world", "depth", "mask"):
            assert torch.equal(getattr(a, field), getattr(b, field)), (i, field)
