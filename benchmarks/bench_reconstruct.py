"""Reconstruction time and accuracy on a synthetic room: N rendered views -> SfM -> reconstruct (gt depth and
a model: its defaults, one scale for all views instead of the per-view alignment, one pass at the training
size, without the refinement at the images' resolution).

    python benchmarks/bench_reconstruct.py [--views 20] [--size 240x320] [--checkpoint RUN] [--out DIR]
                                           [--picture docs/images/reconstruct.png] [--json PATH]

Without --checkpoint a smoke-sized stereo model is trained first (seconds; not accurate). Accuracy is
measured in metres after the Sim(3) of the SfM camera centres onto the ground truth: accuracy (points
to GT mesh), completeness (GT surface seen by the views to points), Chamfer (their mean) and F-score
at --threshold. Times are wall clock of `reconstruct` (SfM reported separately). ``--json PATH`` also writes
the table for docs/benchmarks.md (``benchmarks/report.py``).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--views", type=int, default=20)
    parser.add_argument("--size", default="240x320", help="HxW")
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument(
        "--checkpoint", default=None, help="a trained stereo_depth run (default: train a smoke one)"
    )
    parser.add_argument("--threshold", type=float, default=0.02, help="F-score threshold in metres")
    parser.add_argument("--out", default=None, help="work folder (default: a temporary one)")
    parser.add_argument("--picture", default=None, help="write the picture of docs/reconstruct.md here (PNG)")
    parser.add_argument(
        "--json", metavar="PATH", help="also write the table here (benchmarks/report.py's schema)"
    )
    parser.add_argument(
        "--runs",
        nargs="+",
        metavar="TEXT",
        help="only the runs whose label contains one of these (default all)",
    )
    args = parser.parse_args(argv)
    height, width = (int(x) for x in args.size.split("x"))
    work = Path(args.out or tempfile.mkdtemp(prefix="bench_reconstruct_"))
    work.mkdir(parents=True, exist_ok=True)

    import open3d as o3d

    from equiperceiver.data.colmap import SfmOptions, read_colmap_model, run_sfm
    from equiperceiver.reconstruct import (
        ReconstructOptions,
        apply_sim3,
        reconstruct,
        surface_metrics,
        umeyama,
    )
    from equiperceiver.reconstruct.synthetic import write_synthetic_capture

    t = time.perf_counter()
    cap = write_synthetic_capture(
        work / "scene", num_views=args.views, height=height, width=width, seed=args.seed
    )
    print(f"rendered {args.views} views at {width}x{height} in {time.perf_counter() - t:.1f} s")
    t = time.perf_counter()
    sfm = run_sfm(
        cap.image_dir,
        work / "colmap",
        options=SfmOptions(camera_model="SIMPLE_PINHOLE"),
        progress=False,
        overwrite=True,
    )
    sfm_seconds = time.perf_counter() - t
    model = read_colmap_model(sfm.model_dirs[0])
    print(f"sfm: {len(model.images)}/{args.views} registered, {sfm.num_points} points, {sfm_seconds:.1f} s")
    est = np.stack([-im.cam_from_world[:3, :3].T @ im.cam_from_world[:3, 3] for im in model.images])
    gt = np.stack(
        [-cap.cam_from_world[im.name][:3, :3].T @ cap.cam_from_world[im.name][:3, 3] for im in model.images]
    )
    sim3 = umeyama(est, gt)
    samples = cap.surface_samples()

    checkpoint = args.checkpoint
    if checkpoint is None:
        from equiperceiver.train.runner import run_task

        checkpoint = run_task(
            "tasks/stereo_depth", preset="smoke", out_dir=work / "smoke_run", progress=False
        )

    runs = {
        "gt depth": ReconstructOptions(depth_source="gt", progress=False),
        "model (defaults)": ReconstructOptions(
            depth_source="model", checkpoint=Path(checkpoint), progress=False
        ),
        "model (--align global)": ReconstructOptions(
            depth_source="model", checkpoint=Path(checkpoint), progress=False, align="global"
        ),
        "model (--resolutions 1)": ReconstructOptions(
            depth_source="model", checkpoint=Path(checkpoint), progress=False, resolutions=(1.0,)
        ),
        "model (--no-refine)": ReconstructOptions(
            depth_source="model", checkpoint=Path(checkpoint), progress=False, refine=False
        ),
        "model (--refine-partners 1)": ReconstructOptions(
            depth_source="model", checkpoint=Path(checkpoint), progress=False, refine_partners=1
        ),
    }
    if args.runs:
        runs = {k: v for k, v in runs.items() if any(t in k for t in args.runs)}
    rows = []
    for label, options in runs.items():
        out = (
            work
            / label.split(" ")[0]
            / label.replace(" ", "_").replace("(", "").replace(")", "").replace(",", "").replace("%", "pc")
        )
        result = reconstruct(
            sfm.model_dirs[0], images=cap.image_dir, out_dir=out, options=options, overwrite=True
        )
        rep = result.report
        points = np.asarray(o3d.io.read_point_cloud(str(result.points)).points)
        acc = surface_metrics(
            apply_sim3(points, *sim3), cap.vertices, cap.triangles, samples, threshold=args.threshold
        )
        rows.append(
            {
                "run": label,
                "out": str(out),
                "seconds": rep["timings"]["total"],
                "per_view": rep["timings"]["per_view"],
                "timings": rep["timings"],
                "scale_ratio": rep["scale"]["scale"] * sim3[0],
                "kept": rep["filter"]["kept_fraction"],
                "points": rep["points"]["fused"],
                "triangles": rep["mesh"]["triangles"],
                **acc,
            }
        )
    print(
        json.dumps(
            {
                "views": len(model.images),
                "size": [height, width],
                "sfm_seconds": sfm_seconds,
                "checkpoint": str(checkpoint),
                "rows": rows,
            },
            indent=1,
        )
    )
    print(
        f"\n| run | total s | s/view | scale / true | kept | points | accuracy | completeness | Chamfer | "
        f"F@{100 * args.threshold:g}cm |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['run']} | {r['seconds']:.1f} | {r['per_view']:.2f} | {r['scale_ratio']:.3f} | "
            f"{100 * r['kept']:.1f}% | {r['points']:,} | {100 * r['accuracy_mean']:.2f} cm | "
            f"{100 * r['completeness_mean']:.2f} cm | {100 * r['chamfer']:.2f} cm | {r['fscore']:.3f} |"
        )
    for r in rows:
        stages = ", ".join(f"{k} {v:.2f}" for k, v in r["timings"].items() if k not in ("total", "per_view"))
        print(f"{r['run']}: {stages} s")
    if args.json:
        write_json(args, rows, views=len(model.images), size=(height, width))
    if args.picture:
        write_picture(
            Path(args.picture),
            cap,
            model,
            [Path(r["out"]) / "preview.png" for r in (rows[0], picture_row(rows))],
            runs[rows[0]["run"]].preview_width,
        )
    return 0


def picture_row(rows: list[dict]) -> dict:
    """The model run the picture shows: the defaults where they ran, else the last run."""
    return next((r for r in rows if r["run"] == "model (defaults)"), rows[-1])


def write_json(args, rows: list[dict], *, views: int, size: tuple[int, int]) -> None:
    """The table in benchmarks/report.py's schema."""
    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parent))  # report.py beside this script
    from report import write_results

    f_label = f"F@{100 * args.threshold:g}cm"
    columns = ["run", "total (s)", "s/view", "scale / true", "kept", "points", "accuracy (cm)"]
    columns += ["completeness (cm)", "Chamfer (cm)", f_label]
    table = [
        [r["run"], round(r["seconds"], 1), round(r["per_view"], 2), round(r["scale_ratio"], 3)]
        + [f"{100 * r['kept']:.1f}%", r["points"], round(100 * r["accuracy_mean"], 2)]
        + [round(100 * r["completeness_mean"], 2), round(100 * r["chamfer"], 2), round(r["fscore"], 3)]
        for r in rows
    ]
    write_results(
        args.json,
        title=f"Reconstruction of {views} rendered views of synthetic room {args.seed} ({size[0]}x{size[1]}) "
        "after SfM, Sim(3)-aligned to the ground truth: ground-truth depth, and "
        f"{args.checkpoint or 'a smoke-trained model'} with its defaults and with one option changed",
        script=__file__,
        columns=columns,
        rows=[dict(zip(columns, r)) for r in table],
        threads=torch.get_num_threads(),
    )


def write_picture(path: Path, cap, model, previews: list[Path], width: int) -> None:
    """Input view | gt-depth points, mesh and points from above, over, GT mesh (per-vertex albedo) | model
    points, mesh and points from above (the last model run), all from the preview camera (panels ``width``
    wide, as reconstruct's preview.png); a palette PNG, to stay small."""
    from PIL import Image

    from equiperceiver.reconstruct import preview

    rows = [np.asarray(Image.open(p).convert("RGB")) for p in previews]
    h, w = rows[0].shape[0], width
    names = [im.name for im in model.images]
    poses = np.stack([cap.cam_from_world[n] for n in names])
    ks = np.repeat(cap.intrinsics[None], len(names), axis=0)
    k, pose, size = preview.preview_camera(ks, poses, cap.depth.shape[1:], width=w)
    centre = int(
        np.argmin(
            np.linalg.norm(
                np.stack([-p[:3, :3].T @ p[:3, 3] for p in poses])
                - np.stack([-p[:3, :3].T @ p[:3, 3] for p in poses]).mean(0),
                axis=1,
            )
        )
    )
    photo = np.asarray(Image.open(cap.image_dir / names[centre]).convert("RGB").resize((w, h)))
    import trimesh

    gt_mesh = trimesh.load(cap.scene_dir / "mesh.ply", force="mesh")
    colours = np.asarray(gt_mesh.visual.vertex_colors)[:, :3] / 255.0
    gt_render = preview.render_mesh(
        np.asarray(gt_mesh.vertices), np.asarray(gt_mesh.faces), colours, k, pose, size
    )
    top = preview.side_by_side([photo, rows[0]])
    bottom = preview.side_by_side([gt_render[:h, :w], rows[1]])
    grid = np.full((top.shape[0] + bottom.shape[0] + 4, max(top.shape[1], bottom.shape[1]), 3), 255, np.uint8)
    grid[: top.shape[0], : top.shape[1]] = top
    grid[top.shape[0] + 4 :, : bottom.shape[1]] = bottom
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(grid).quantize(colors=192, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)
    print(f"picture: {path} ({path.stat().st_size / 1024:.0f} KB)")


if __name__ == "__main__":
    raise SystemExit(main())
