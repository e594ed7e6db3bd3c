"""An in-memory cache around a map-style dataset (render or read each sample once)."""

from __future__ import annotations

import pickle

from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from equiperceiver.progress import bars_shown


class _Chunks(Dataset):
    """Item ``k``: the samples ``[k chunk, (k + 1) chunk)`` of ``dataset`` as pickled ``(index, sample)``
    pairs. Pickled here, they reach the parent as plain bytes: tensors passed as they are would each keep a
    shared-memory file descriptor open there, thousands of them for a cache of rendered sets."""

    def __init__(self, dataset: Dataset, chunk: int):
        self.dataset, self.chunk = dataset, chunk

    def __len__(self) -> int:
        return -(-len(self.dataset) // self.chunk)

    def __getitem__(self, k: int) -> list:
        stop = min(len(self.dataset), (k + 1) * self.chunk)
        return pickle.dumps([(i, self.dataset[i]) for i in range(k * self.chunk, stop)])


class CachedDataset(Dataset):
    """Keeps every sample after its first access; ``fill()`` loads all of them with a progress bar (none
    inside a quiet command: :mod:`equiperceiver.progress`)."""

    def __init__(self, dataset: Dataset, *, description: str = "data"):
        self.dataset = dataset
        self.description = description
        self._items: dict[int, object] = {}

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int):
        if index not in self._items:
            self._items[index] = self.dataset[index]
        return self._items[index]

    def fill(self, *, progress: bool = True, workers: int = 0, chunk: int = 1) -> "CachedDataset":
        """Load every sample not yet cached. With ``workers > 0`` they are made in that many worker
        processes, ``chunk`` consecutive samples per task (e.g. the camera sets of one scene, so a worker
        builds each scene once); the samples must not depend on the order they are made in."""
        bar = tqdm(
            total=len(self),
            desc=self.description,
            unit="sample",
            disable=not bars_shown(progress),
            dynamic_ncols=True,
        )
        bar.update(len(self._items))
        if workers > 0 and len(self._items) < len(self):
            loader = DataLoader(_Chunks(self.dataset, max(1, chunk)), batch_size=None, num_workers=workers)
            for chunk_bytes in loader:
                pairs = pickle.loads(chunk_bytes)  # made by this process's own workers
                for i, sample in pairs:
                    self._items.setdefault(i, sample)
                bar.update(len(pairs))
        for i in range(len(self)):
            if i not in self._items:
                self[i]
                bar.update(1)
        bar.close()
        return self
