"""Everything that brings data into the framework, behind one view structure (:class:`Views`).

* :mod:`~equiperceiver.data.synthetic`: built-in random rooms, ray-cast with Open3D; datasets on the
  fly (:class:`SyntheticDataset`) or from a folder written by ``equiperceiver synth``
  (:class:`SyntheticFolderDataset`).
* :mod:`~equiperceiver.data.colmap`: COLMAP models through pycolmap (:func:`load_colmap`) and SfM
  (:func:`run_sfm`).
* :mod:`~equiperceiver.data.rgbd`: ScanNet and TUM RGB-D layouts (:func:`load_scannet`, :func:`load_tum`).
* :mod:`~equiperceiver.data.pairs`: stereo pairs by frame gap, pose distance or pair-list file;
  :class:`PairDataset`.
* :func:`collate_views`: batching. :class:`DataError` (of :mod:`equiperceiver.errors`): the one error type for
  bad input. Files are read and written by :mod:`equiperceiver.files`.

Heavy dependencies load on first use: Open3D when a scene is rendered, pycolmap when a model is read.
"""

# Views and PointCloud live in equiperceiver.containers; re-exported here for one release
from equiperceiver.containers import PointCloud, Views
from equiperceiver.data.collate import collate_views
from equiperceiver.data.colmap import (
    ColmapModel,
    ColmapScene,
    SfmOptions,
    SfmResult,
    load_colmap,
    read_colmap_model,
    run_sfm,
)
from equiperceiver.data.errors import SkippedFrame, SkippedFramesWarning
from equiperceiver.data.pairs import (
    PairDataset,
    PairEntry,
    ScenePair,
    ViewsSource,
    pairs_by_frame_gap,
    pairs_by_pose_distance,
    read_pair_list,
    resolve_pairs,
)
from equiperceiver.data.rgbd import RGBDFrame, RGBDSequence, load_scannet, load_tum
from equiperceiver.data.synthetic.dataset import (
    SyntheticDataset,
    SyntheticFolderDataset,
)
from equiperceiver.data.synthetic.generate import SynthConfig
from equiperceiver.data.synthetic.scene_folder import SyntheticSceneFolder
from equiperceiver.data.synthetic.write import write_synthetic_dataset
from equiperceiver.errors import DataError

__all__ = [
    "ColmapModel",
    "ColmapScene",
    "DataError",
    "PairDataset",
    "PairEntry",
    "PointCloud",
    "RGBDFrame",
    "RGBDSequence",
    "ScenePair",
    "SfmOptions",
    "SfmResult",
    "SkippedFrame",
    "SkippedFramesWarning",
    "SynthConfig",
    "SyntheticDataset",
    "SyntheticFolderDataset",
    "SyntheticSceneFolder",
    "Views",
    "ViewsSource",
    "collate_views",
    "load_colmap",
    "load_scannet",
    "load_tum",
    "pairs_by_frame_gap",
    "pairs_by_pose_distance",
    "read_colmap_model",
    "read_pair_list",
    "resolve_pairs",
    "run_sfm",
    "write_synthetic_dataset",
]
