"""``equiperceiver reconstruct COLMAP_DIR --out OUT_DIR``: dense point cloud and mesh of a COLMAP-posed image set."""

from __future__ import annotations

import argparse


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "reconstruct",
        help="dense reconstruction of a COLMAP model (or a folder of photos): points.ply, mesh.ply, preview.png",
        description="For every registered image pick partner views (co-visibility of the sparse points, pose distance "
        "as fallback), get its depth (a trained stereo checkpoint, ground-truth depth files or COLMAP dense depth maps), "
        "scale metric depth into the model's units with the sparse points, keep the depths that agree across views, and "
        "fuse them into a coloured point cloud and a mesh (Open3D). Outputs live in the COLMAP model's frame and units. "
        "A folder of images without a model goes through SfM first (OUT_DIR/colmap).",
    )
    parser.add_argument("colmap_dir", metavar="COLMAP_DIR",
                        help="COLMAP model folder, a project folder with sparse/0, or a folder of images (SfM runs first)")
    parser.add_argument("--images", default=None, metavar="DIR", help="the images the model names (default: images/ beside the model)")
    parser.add_argument("--checkpoint", default=None, metavar="RUN_OR_CKPT", help="trained stereo run or checkpoint folder")
    parser.add_argument("--out", required=True, metavar="OUT_DIR", help="output folder")
    parser.add_argument("--depth-source", choices=("model", "gt", "colmap"), default=None,
                        help="model (default with --checkpoint), gt (depth files beside the images) or colmap "
                             "(stereo/depth_maps/*.geometric.bin)")
    parser.add_argument("--views", type=_positive_int, default=4, metavar="N",
                        help="partner views per image: stereo partners and consistency neighbours (default 4)")
    parser.add_argument("--mesh", choices=("tsdf", "poisson", "none"), default="tsdf", help="mesh method (default tsdf)")
    parser.add_argument("--voxel", type=float, default=None, metavar="SIZE",
                        help="fusion voxel size in model units (default: median depth / 150)")
    parser.add_argument("--metric", action="store_true", help="the model frame is metric: skip the scale estimate")
    parser.add_argument("--max-image-side", type=int, default=640, metavar="PX",
                        help="shrink images to this longer side (default 640; 0 = full size)")
    parser.add_argument("--depth-dir", default=None, metavar="DIR", help="gt: depth files folder (default IMAGES/../depth)")
    parser.add_argument("--depth-units", type=float, default=None, metavar="PER_METRE",
                        help="gt: 16-bit PNG depth units per metre (default: cameras.json beside the images, else 1000)")
    parser.add_argument("--colmap-depth-dir", default=None, metavar="DIR", help="colmap: the stereo/depth_maps folder")
    parser.add_argument("--min-consistent", type=int, default=2, metavar="K",
                        help="neighbours that must agree with a depth to keep it (default 2; 0 = no filtering)")
    parser.add_argument("--consistency-px", type=float, default=1.0, help="reprojection tolerance in pixels (default 1)")
    parser.add_argument("--consistency-depth", type=float, default=0.01, help="relative depth tolerance (default 0.01)")
    parser.add_argument("--poisson-depth", type=int, default=9, help="Poisson octree depth (default 9)")
    parser.add_argument("--poisson-trim", type=float, default=0.02,
                        help="share of lowest-density Poisson vertices removed (default 0.02; 0 keeps it closed)")
    parser.add_argument("--batch-size", type=_positive_int, default=4, help="stereo pairs per forward pass (default 4)")
    parser.add_argument("--device", default="cpu", help="cpu (default), cuda or auto")
    parser.add_argument("--camera-model", default=None,
                        help="SfM camera model for a folder of images (default SIMPLE_RADIAL; SIMPLE_PINHOLE with gt depth)")
    parser.add_argument("--overwrite", action="store_true", help="replace an earlier result in OUT_DIR")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from equiperceiver.data.colmap import SfmOptions
    from equiperceiver.data.errors import DataError
    from equiperceiver.reconstruct import ReconstructOptions, reconstruct

    source = args.depth_source or ("model" if args.checkpoint else None)
    if source is None:
        raise SystemExit("equiperceiver reconstruct: pass --checkpoint RUN_OR_CKPT (a trained stereo model), "
                         "or --depth-source gt|colmap")
    try:
        options = ReconstructOptions(
            depth_source=source, checkpoint=Path(args.checkpoint) if args.checkpoint else None, partners=args.views,
            mesh=args.mesh, voxel=args.voxel, metric=args.metric, max_image_side=args.max_image_side or None,
            depth_dir=Path(args.depth_dir) if args.depth_dir else None, depth_units_per_metre=args.depth_units,
            colmap_depth_dir=Path(args.colmap_depth_dir) if args.colmap_depth_dir else None,
            min_consistent=args.min_consistent, consistency_px=args.consistency_px,
            consistency_depth=args.consistency_depth, poisson_depth=args.poisson_depth, poisson_trim=args.poisson_trim,
            batch_size=args.batch_size, device=args.device, progress=not args.no_progress,
        )
    except ValueError as exc:
        raise SystemExit(f"equiperceiver reconstruct: {exc}") from None
    sfm = None
    if args.camera_model:
        sfm = SfmOptions(camera_model=args.camera_model)
    try:
        result = reconstruct(args.colmap_dir, images=args.images, out_dir=args.out, options=options,
                             overwrite=args.overwrite, sfm_options=sfm)
    except (DataError, FileNotFoundError) as exc:
        raise SystemExit(f"equiperceiver reconstruct: {exc}") from None
    rep = result.report
    mesh = rep["mesh"]
    print(f"{rep['num_views']} views, scale {rep['scale']['scale']:.6g} model units per depth unit "
          f"({rep['scale']['method']}), kept {100 * rep['filter']['kept_fraction']:.1f}% of the depths; "
          f"{rep['points']['fused']:,} points"
          + (f", mesh {mesh['vertices']:,} vertices / {mesh['triangles']:,} triangles" if mesh["method"] != "none" else "")
          + f"; {rep['timings']['total']:.1f} s ({rep['timings']['per_view']:.2f} s per view)")
    if mesh["method"] != "none" and mesh["triangles"] == 0:
        print(f"warning: the {mesh['method']} mesh is empty (too few consistent depths); mesh.ply holds no faces")
    print(f"wrote {result.points}" + (f", {result.mesh}" if result.mesh else "") + f", {result.preview}, {result.report_path}")
    return 0
