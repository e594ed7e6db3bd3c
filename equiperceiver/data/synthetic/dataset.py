"""Torch datasets of synthetic camera sets: generated on the fly, or read from a folder written by ``synth``.

Both yield one :class:`Views` per camera set: ``V = 2 + num_extra_views`` views, view 0 and 1 the
stereo pair, then the extra views; float32 images ``(V, 3, H, W)``, intrinsics ``(V, 3, 3)``,
``cam_from_world (V, 4, 4)``, depth ``(V, H, W)`` (metres), mask ``(V, H, W)``, camera-frame
normals ``(V, 3, H, W)`` and names. Batch them with :func:`equiperceiver.data.collate_views`.
"""

from __future__ import annotations

from pathlib import Path

from torch.utils.data import Dataset

from equiperceiver.containers import Views
from equiperceiver.data.errors import OnBadFrame
from equiperceiver.data.synthetic.generate import (
    SceneCache,
    SynthConfig,
    generate_views,
)
from equiperceiver.data.synthetic.scene_folder import SyntheticSceneFolder, read_dataset_meta


class SyntheticDataset(Dataset):
    """Camera sets rendered on demand: item ``i`` is set ``i % sets_per_scene`` of scene
    ``i // sets_per_scene``.

    Item ``i`` depends only on ``(config, seed, i)`` — the same in every worker and every epoch — and
    equals set ``i % sets_per_scene`` of ``scene_{i // sets_per_scene}`` written by
    ``write_synthetic_dataset`` with the same config and seed (up to PNG quantisation). The last
    ``cache_scenes`` scenes stay built per worker, so read items scene by scene where possible.
    """

    def __init__(
        self,
        *,
        config: SynthConfig | None = None,
        num_scenes: int,
        sets_per_scene: int = 1,
        seed: int = 0,
        cache_scenes: int = 2,
    ):
        if num_scenes < 1 or sets_per_scene < 1:
            raise ValueError(
                f"need num_scenes >= 1 and sets_per_scene >= 1, got {num_scenes}, {sets_per_scene}"
            )
        self.config = config or SynthConfig()
        self.num_scenes, self.sets_per_scene, self.seed = num_scenes, sets_per_scene, seed
        self.cache_scenes = cache_scenes
        self._cache: SceneCache | None = None

    def __len__(self) -> int:
        return self.num_scenes * self.sets_per_scene

    def __getitem__(self, index: int) -> Views:
        if not 0 <= index < len(self):
            raise IndexError(f"index {index} out of range for {len(self)} camera sets")
        if self._cache is None:
            self._cache = SceneCache(self.config, self.seed, capacity=self.cache_scenes)
        return generate_views(
            self._cache, scene_index=index // self.sets_per_scene, set_index=index % self.sets_per_scene
        )

    def __getstate__(self) -> dict:
        # Open3D scenes do not pickle: each DataLoader worker builds its own cache.
        return {**self.__dict__, "_cache": None}


class SyntheticFolderDataset(Dataset):
    """The camera sets of a dataset folder written by ``equiperceiver synth``, in scene order.

    Opening checks every scene's ``cameras.json`` and the files it lists (see
    :class:`SyntheticSceneFolder`); ``skipped`` gathers what ``on_bad_frame="skip"`` left out.
    """

    def __init__(self, root: str | Path, *, normals: bool = True, on_bad_frame: OnBadFrame = "raise"):
        self.root = Path(root)
        self.meta = read_dataset_meta(self.root)
        self.normals = normals
        self.scenes = [
            SyntheticSceneFolder(self.root / name, on_bad_frame=on_bad_frame) for name in self.meta["scenes"]
        ]
        self.skipped = [s for scene in self.scenes for s in scene.skipped]
        self._index = [(i, k) for i, scene in enumerate(self.scenes) for k in range(len(scene.sets))]

    def __len__(self) -> int:
        return len(self._index)

    def __getitem__(self, index: int) -> Views:
        scene_index, set_index = self._index[index]
        scene = self.scenes[scene_index]
        return scene.load_views(scene.sets[set_index], normals=self.normals)
