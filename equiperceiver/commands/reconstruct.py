"""``equiperceiver reconstruct COLMAP_DIR --out OUT_DIR``: dense point cloud and mesh of a COLMAP-posed image
set."""

from __future__ import annotations

import argparse

from equiperceiver.commands.common import (
    add_posed_image_arguments,
    device_from_args,
    positive_int,
    print_json,
    say,
)
from equiperceiver.reconstruct.confidence import DEFAULT_MIN_CONFIDENCE
from equiperceiver.reconstruct.view_alignment import ALIGN_MODES
from equiperceiver.scenes.normalise import DEFAULT_SCENE_DEPTH


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "reconstruct",
        help="dense reconstruction of a COLMAP model (or a folder of photos): points.ply, mesh.ply|glb|obj, "
        "preview.png",
        description="For every registered image pick partner views (co-visibility of the sparse points, "
        "pose distance as fallback), get its depth (a trained stereo checkpoint, ground-truth depth files "
        "or COLMAP dense depth maps), show the model the poses in metres (scene scale from the sparse "
        "points, --metric or --scale) and map its depth back, check each view's depth against the sparse "
        "points, drop low-confidence depth, keep the depths that agree across views, and fuse them into a "
        "coloured point cloud and a mesh (Open3D). Outputs live in the COLMAP model's frame and units. A "
        "folder of images without a model goes through SfM first (OUT_DIR/colmap).",
    )
    parser.add_argument(
        "colmap_dir",
        metavar="COLMAP_DIR",
        help="COLMAP model folder, a project folder with sparse/0, or a folder of images (SfM runs first)",
    )
    add_posed_image_arguments(
        parser,
        scene_depth=DEFAULT_SCENE_DEPTH,
        summary="the run's report (report.json) and the files written",
        device_what="the depth model",
        notes={
            "--checkpoint": "; with --depth-source model (the default)",
            "--metric": ", no scale estimate (reported as a check)",
        },
    )
    parser.add_argument(
        "--depth-source",
        choices=("model", "gt", "colmap"),
        default=None,
        help="model (default), gt (depth files beside the images) or colmap "
        "(stereo/depth_maps/*.geometric.bin)",
    )
    parser.add_argument(
        "--views",
        type=positive_int,
        default=4,
        metavar="N",
        help="partner views per image: stereo partners and consistency neighbours (default 4)",
    )
    parser.add_argument(
        "--refine-partners",
        type=positive_int,
        default=None,
        metavar="N",
        help="with --refine, match each image only against its N best partners (faster; default: against "
        "all its partners)",
    )
    parser.add_argument(
        "--mesh", choices=("tsdf", "poisson", "none"), default="tsdf", help="mesh method (default tsdf)"
    )
    parser.add_argument(
        "--format",
        choices=("ply", "glb", "obj"),
        default="ply",
        dest="mesh_format",
        help="mesh file format: ply (default, Open3D), glb or obj (trimesh), all with vertex colours; "
        "the point cloud is always points.ply",
    )
    parser.add_argument(
        "--voxel",
        type=float,
        default=None,
        metavar="SIZE",
        help="fusion voxel size in model units (default: median depth / 150)",
    )
    parser.add_argument(
        "--align",
        choices=ALIGN_MODES,
        default="auto",
        help="model depth, after the global sparse-point scale: align each view to the sparse points it sees "
        "by a scale, a scale and shift (affine), whichever predicts held-out points better (auto, the "
        "default), or not at all (global); not with --metric/--scale",
    )
    parser.add_argument(
        "--min-confidence",
        type=float,
        default=DEFAULT_MIN_CONFIDENCE,
        metavar="C",
        help="drop depths whose confidence (0-1; a refined view's: the refined depth's) is below C before "
        "the consistency filter "
        f"(default {DEFAULT_MIN_CONFIDENCE:g}; needs a model with a confidence output)",
    )
    parser.add_argument(
        "--depth-dir", default=None, metavar="DIR", help="gt: depth files folder (default IMAGES/../depth)"
    )
    parser.add_argument(
        "--depth-units",
        type=float,
        default=None,
        metavar="PER_METRE",
        help="gt: 16-bit PNG depth units per metre (default: cameras.json beside the images, else 1000)",
    )
    parser.add_argument(
        "--colmap-depth-dir", default=None, metavar="DIR", help="colmap: the stereo/depth_maps folder"
    )
    parser.add_argument(
        "--min-consistent",
        type=int,
        default=None,
        metavar="K",
        help="neighbours that must agree with a depth to keep it (0 = no filtering; default 2 for gt/colmap "
        "depth, 1 for model depth)",
    )
    parser.add_argument(
        "--consistency-px",
        type=float,
        default=None,
        help="reprojection tolerance in pixels (default 1; model depth with --no-refine: one pixel of the "
        "model's resolution)",
    )
    parser.add_argument(
        "--consistency-depth",
        type=float,
        default=None,
        help="relative depth tolerance (default 0.01; model depth with --no-refine 0.05)",
    )
    parser.add_argument("--poisson-depth", type=int, default=9, help="Poisson octree depth (default 9)")
    parser.add_argument(
        "--poisson-trim",
        type=float,
        default=0.02,
        help="share of lowest-density Poisson vertices removed (default 0.02; 0 keeps it closed)",
    )
    parser.add_argument(
        "--camera-model",
        default=None,
        help="SfM camera model for a folder of images (default SIMPLE_RADIAL; SIMPLE_PINHOLE with gt depth)",
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from equiperceiver.config import ConfigError
    from equiperceiver.data.colmap import SfmOptions
    from equiperceiver.files import check_writable_dir
    from equiperceiver.pretrained import DEFAULT_STEREO
    from equiperceiver.reconstruct import ReconstructOptions, reconstruct

    device = device_from_args(args)
    source = args.depth_source or "model"
    checkpoint = args.checkpoint
    if source == "model" and checkpoint is None:
        checkpoint = DEFAULT_STEREO
        say(args, f"no --checkpoint: using the shipped model {DEFAULT_STEREO}")
    try:
        options = ReconstructOptions(
            depth_source=source,
            checkpoint=checkpoint,
            partners=args.views,
            mesh=args.mesh,
            mesh_format=args.mesh_format,
            voxel=args.voxel,
            metric=args.metric,
            scale=args.scale,
            scene_depth=args.scene_depth,
            align=args.align,
            resolutions=args.resolutions,
            refine=args.refine,
            refine_partners=args.refine_partners,
            refine_window=args.refine_window,
            min_confidence=args.min_confidence,
            max_image_side=args.max_image_side or None,
            depth_dir=Path(args.depth_dir) if args.depth_dir else None,
            depth_units_per_metre=args.depth_units,
            colmap_depth_dir=Path(args.colmap_depth_dir) if args.colmap_depth_dir else None,
            min_consistent=args.min_consistent,
            consistency_px=args.consistency_px,
            consistency_depth=args.consistency_depth,
            poisson_depth=args.poisson_depth,
            poisson_trim=args.poisson_trim,
            batch_size=args.batch_size,
            device=device,
            progress=not args.quiet,
            task=args.task,
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    check_writable_dir(args.out, "--out")
    sfm = None
    if args.camera_model:
        sfm = SfmOptions(camera_model=args.camera_model)
    result = reconstruct(
        args.colmap_dir,
        images=args.images,
        out_dir=args.out,
        options=options,
        overwrite=args.overwrite,
        sfm_options=sfm,
    )
    from equiperceiver.scenes.agreement import agreement_line
    from equiperceiver.scenes.normalise import SceneNormalisation

    rep = result.report
    if args.json:
        written = {"points": result.points, "mesh": result.mesh, "preview": result.preview}
        print_json({"outputs": {**written, "report": result.report_path}, "report": rep})
        return 0
    mesh = rep["mesh"]
    norm = rep["scale"]["normalisation"]
    if norm is not None:
        print(
            SceneNormalisation(
                metres_per_unit=norm["metres_per_unit"],
                method=norm["method"],
                median_sparse_depth=norm["median_sparse_depth_units"],
                scene_depth=norm["scene_depth_m"],
            ).describe()
        )
    print("agreement with the sparse points (" + rep["sparse_agreement"]["depth"] + "):")
    for name, a in rep["sparse_agreement"]["views"].items():
        print(agreement_line(name, a))
    fits = rep["scale"]["alignment"]["views"]
    if fits:
        print(
            f"per-view alignment ({rep['scale']['alignment']['mode']}): "
            + ", ".join(f"{n} {f['method']} x{f['scale']:.3g}{f['shift']:+.3g}" for n, f in fits.items())
        )
    print(
        f"{rep['num_views']} views, scale {rep['scale']['scale']:.6g} model units per depth unit "
        f"({rep['scale']['method']}), kept {100 * rep['filter']['kept_fraction']:.1f}% of the depths; "
        f"{rep['points']['fused']:,} points"
        + (
            f", mesh {mesh['vertices']:,} vertices / {mesh['triangles']:,} triangles"
            if mesh["method"] != "none"
            else ""
        )
        + f"; {rep['timings']['total']:.1f} s ({rep['timings']['per_view']:.2f} s per view)"
    )
    if mesh["method"] != "none" and mesh["triangles"] == 0:
        print(
            f"warning: the {mesh['method']} mesh is empty (too few consistent depths); {result.mesh.name} "
            "holds no faces"
        )
    print(
        f"wrote {result.points}"
        + (f", {result.mesh}" if result.mesh else "")
        + f", {result.preview}, {result.report_path}"
    )
    return 0
