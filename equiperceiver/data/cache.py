"""An in-memory cache around a map-style dataset (render or read each sample once)."""

from __future__ import annotations

from torch.utils.data import Dataset
from tqdm import tqdm


class CachedDataset(Dataset):
    """Keeps every sample after its first access; ``fill()`` loads all of them with a progress bar."""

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

    def fill(self, *, progress: bool = True) -> "CachedDataset":
        for i in tqdm(
            range(len(self)), desc=self.description, unit="sample", disable=not progress, dynamic_ncols=True
        ):
            self[i]
        return self
