"""The Python API on real posed photos without their sparse points: ``equiperceiver.load(M).predict_depth`` on
a COLMAP model's registered images and poses (as a user with posed photos alone calls it), scored per view
against the model's sparse points (:func:`equiperceiver.scenes.agreement.view_agreement`: rank correlation
and median-scaled abs_rel), which the prediction never sees. Rows, for the shipped EPIO and the DeFiNe + CCJ
baseline (:data:`MODELS`), each in :data:`RUNS`: the defaults, the
refinement without its coarse first sweep (``RefineOptions(coarse_side=0)``: the fine planes cover the
model's depth range alone), and the model alone.

    python benchmarks/predict_colmap.py SCENE [--models pretrained:stereo-epio ...] [--json PATH]

SCENE holds ``sparse/0`` (or ``sparse``) and ``images``; the images are shrunk to a longer side of 640 as
``reconstruct`` does. The poses' units become metres by the scene-depth normalisation ``reconstruct`` uses
(the median sparse depth at 2.5 m: the only use of the sparse points before scoring). Each view is paired
with its API-default partners. Seconds per view exclude loading.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _runs import add_json_argument, markdown_table, write_results  # noqa: E402

#: label -> predict_depth keyword arguments (built lazily: they name package classes)
RUNS = {
    "refine (defaults)": lambda R: {},
    "refine without the coarse sweep (coarse_side=0)": lambda R: {"refine_options": R(coarse_side=0)},
    "model alone (refine=False)": lambda R: {"refine": False},
}
MODELS = ["pretrained:stereo-epio", "pretrained:stereo-define-ccj"]
COLUMNS = ["model", "run", "rank correlation per view", "median-scaled abs_rel per view", "s/view"]
MAX_SIDE = 640


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("scene", type=Path, help="a folder with sparse/0 (or sparse) and images")
    parser.add_argument("--models", nargs="+", default=MODELS, help="checkpoints or pretrained:NAME")
    parser.add_argument("--title", default=None, help="the table's title (default: names the scene)")
    add_json_argument(parser)
    args = parser.parse_args(argv)

    import numpy as np

    import equiperceiver
    from equiperceiver.data.colmap import load_colmap
    from equiperceiver.scenes.agreement import view_agreement
    from equiperceiver.scenes.inputs import find_model_dir
    from equiperceiver.scenes.normalise import scene_normalisation
    from equiperceiver.stereo.refine import RefineOptions

    model_dir = find_model_dir(args.scene)
    if model_dir is None:
        raise SystemExit(f"{args.scene}: expected a COLMAP model in it, in sparse/0 or in sparse")
    scene = load_colmap(model_dir, args.scene / "images", max_image_side=MAX_SIDE)
    views = scene.views
    cam_from_world = views.cam_from_world.double().numpy()
    metres_per_unit = scene_normalisation(
        cam_from_world, scene.points_xyz, scene.observations
    ).metres_per_unit
    images = views.images.permute(0, 2, 3, 1).numpy()
    K, world_from_cam = views.intrinsics.numpy(), np.linalg.inv(cam_from_world)
    rows = []
    for name in args.models:
        predictor = equiperceiver.load(name, device="cpu")
        call = dict(metres_per_unit=metres_per_unit)
        predictor.predict_depth(images[:2], K[:2], world_from_cam[:2], **call)  # warm-up, not timed
        for label, kwargs in RUNS.items():
            start = time.perf_counter()
            pred = predictor.predict_depth(images, K, world_from_cam, **call, **kwargs(RefineOptions))
            seconds = time.perf_counter() - start
            agreement = []
            for i, (index, xy) in enumerate(scene.observations):
                depth = np.asarray(pred.depth[i], dtype=np.float64)
                agreement.append(view_agreement(depth, cam_from_world[i], scene.points_xyz[index], xy))
            rows.append(
                {
                    "model": name,
                    "run": label,
                    "rank correlation per view": " / ".join(f"{a['spearman']:.3f}" for a in agreement),
                    "median-scaled abs_rel per view": " / ".join(
                        f"{a['abs_rel_median_scaled']:.3f}" for a in agreement
                    ),
                    "s/view": round(seconds / views.num_views, 2),
                }
            )
            print(rows[-1], flush=True)
    print(markdown_table(COLUMNS, [[r[c] for c in COLUMNS] for r in rows]))
    if args.json:
        write_results(
            args.json,
            title=args.title
            or f"predict_depth on the {views.num_views} posed photos of {args.scene.name} without their "
            "sparse points, scored against them",
            script=__file__,
            columns=COLUMNS,
            rows=rows,
            threads="torch's default (all cores)",
            note=f"The images are at a longer side of {MAX_SIDE}, each view with the API's default partners.",
        )


if __name__ == "__main__":
    main()
