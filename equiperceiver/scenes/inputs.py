"""Where the model and the images are: a COLMAP model folder, a COLMAP project, or a bare folder of photos
(SfM first)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from equiperceiver.data.colmap import (
    IMAGE_SUFFIXES,
    ColmapScene,
    SfmOptions,
    SfmResult,
    images_file,
    load_colmap,
    model_image_names,
    read_colmap_model,
    run_sfm,
)
from equiperceiver.errors import DataError
from equiperceiver.scenes.outputs import check_distinct_stems


@dataclass(kw_only=True)
class Inputs:
    """``model_dir``: the sparse model used (None while SfM is still to run on the folder of images);
    ``image_dir``: the folder its image names are relative to; ``sfm``: the SfM run made here when the input
    was a folder of images (else None)."""

    model_dir: Path | None
    image_dir: Path
    sfm: SfmResult | None = None


def _is_model(folder: Path) -> bool:
    return any((folder / f"cameras{s}").is_file() for s in (".bin", ".txt"))


def find_model_dir(path: Path) -> Path | None:
    """``path`` itself, ``path/sparse/0``, ``path/sparse`` or ``path/0`` when it holds
    ``cameras.bin/.txt``."""
    for candidate in (path, path / "sparse" / "0", path / "sparse", path / "0"):
        if candidate.is_dir() and _is_model(candidate):
            return candidate
    return None


def _has_images(folder: Path) -> bool:
    return any(p.suffix.lower() in IMAGE_SUFFIXES for p in folder.rglob("*") if p.is_file())


def find_inputs(path: str | Path, images: str | Path | None) -> Inputs:
    """Find the model and images, writing nothing; ``model_dir`` is None when ``path`` is a folder of images
    without a model (:func:`run_sfm_if_needed` makes one)."""
    path = Path(path)
    if not path.exists():
        raise DataError(path, "COLMAP model or image folder not found")
    if not path.is_dir():
        raise DataError(path, "expected a folder (a COLMAP model, a COLMAP project with sparse/, or images)")
    model_dir = find_model_dir(path)
    if model_dir is not None:
        if images is not None:
            image_dir = Path(images)
            if not image_dir.is_dir():
                raise DataError(
                    image_dir, "image folder not found" if not image_dir.exists() else "not a folder"
                )
        else:
            candidates = [model_dir.parent / "images", model_dir.parent.parent / "images", path / "images"]
            image_dir = next((c for c in candidates if c.is_dir()), None)
            if image_dir is None:
                raise DataError(model_dir, "no image folder given (--images) and none found beside the model")
        return Inputs(model_dir=model_dir, image_dir=image_dir)
    if (path / "sparse").is_dir():
        raise DataError(
            path / "sparse", "the COLMAP model is empty: no cameras.bin/.txt in sparse/ or sparse/0"
        )
    if not _has_images(path):
        raise DataError(
            path,
            f"neither a COLMAP model (cameras.bin/.txt) nor a folder of images ({', '.join(IMAGE_SUFFIXES)})",
        )
    if images is not None and Path(images).resolve() != path.resolve():
        raise DataError(
            path, f"is a folder of images without a model; --images {images} would not be used (leave it out)"
        )
    return Inputs(model_dir=None, image_dir=path)


def sfm_files(found: Inputs, out_dir: Path) -> list[Path]:
    """What SfM will write into ``out_dir/colmap`` (nothing when ``found`` has a model)."""
    return (
        []
        if found.model_dir is not None
        else [out_dir / "colmap" / "database.db", out_dir / "colmap" / "sparse"]
    )


def view_names(found: Inputs) -> list[str]:
    """The names the run's views will have, checked to name distinct output files: the model's registered
    images; before SfM every image in the folder (SfM registers some of them)."""
    if found.model_dir is None:
        names = sorted(
            p.relative_to(found.image_dir).as_posix()
            for p in found.image_dir.rglob("*")
            if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
        )
        check_distinct_stems(names, found.image_dir)
    else:
        names = model_image_names(found.model_dir)
        check_distinct_stems(names, images_file(found.model_dir))
    return names


def run_sfm_if_needed(
    found: Inputs, *, out_dir: Path, sfm_options: SfmOptions, progress: bool = True, overwrite: bool = False
) -> Inputs:
    """``found`` with a model: as it is; else with the model SfM makes in ``out_dir/colmap`` (replacing an
    earlier one only with ``overwrite``)."""
    if found.model_dir is not None:
        return found
    sfm = run_sfm(
        found.image_dir, out_dir / "colmap", options=sfm_options, progress=progress, overwrite=overwrite
    )
    return Inputs(model_dir=sfm.model_dirs[0], image_dir=found.image_dir, sfm=sfm)


def resolve_inputs(
    path: str | Path,
    images: str | Path | None,
    *,
    out_dir: Path,
    sfm_options: SfmOptions,
    progress: bool = True,
    overwrite: bool = False,
) -> Inputs:
    """Find the model and images; run SfM into ``out_dir/colmap`` when ``path`` is a folder of images without
    a model (an earlier SfM there is replaced only with ``overwrite``)."""
    found = find_inputs(path, images)
    return run_sfm_if_needed(
        found, out_dir=out_dir, sfm_options=sfm_options, progress=progress, overwrite=overwrite
    )


def load_registered(
    found: Inputs, *, max_image_side: int | None, what: str
) -> tuple[ColmapScene, np.ndarray, list[str]]:
    """The registered images of ``found`` (:func:`~equiperceiver.data.colmap.load_colmap`: resized,
    undistorted), their float64 ``cam_from_world (V, 4, 4)`` in view order, and the warnings raised while
    loading (skipped images). ``what`` names the job in the error when fewer than 2 images are registered."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scene = load_colmap(found.model_dir, found.image_dir, max_image_side=max_image_side)
    check_distinct_stems(scene.views.names, images_file(found.model_dir))
    if scene.views.num_views < 2:
        raise DataError(
            found.model_dir,
            f"{what} needs at least 2 registered images, the model has {scene.views.num_views}",
        )
    poses = {
        im.name: im.cam_from_world for im in read_colmap_model(found.model_dir, on_bad_frame="skip").images
    }
    return scene, np.stack([poses[n] for n in scene.views.names]), [str(w.message) for w in caught]
