"""Benchmark: synthetic views rendered per second (Open3D ray casting + procedural shading), CPU.

Run from a source checkout:  python benchmarks/bench_synth.py [--size 240x320] [--views 40] [--scenes 3]
    [--items 8] [--photo] [--json PATH]

``--photo`` times the stereo task's handheld-photo variety (``photo_synth_config``: cluttered rooms and
outdoor yards, photo textures, 1-3 lights, a random camera per set, exposure and vignetting).

Prints, for the given size: shaded views/s (texture + lighting + shadow rays), geometry-only
views/s (depth, normals, mask), and end-to-end camera sets/s of ``SyntheticDataset`` (scene build,
camera sampling and rendering of each stereo pair, one scene per item: the worst case). ``--json PATH`` also
writes them for docs/benchmarks.md (``benchmarks/report.py``).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="240x320", help="HxW (default 240x320)")
    parser.add_argument("--views", type=int, default=40, help="views rendered per scene")
    parser.add_argument("--scenes", type=int, default=3, help="scenes averaged over")
    parser.add_argument("--items", type=int, default=8, help="SyntheticDataset items timed end to end")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--photo", action="store_true", help="the handheld-photo variety (stereo task default)"
    )
    parser.add_argument(
        "--json", metavar="PATH", help="also write the result here (benchmarks/report.py's schema)"
    )
    args = parser.parse_args()
    height, width = (int(x) for x in args.size.lower().split("x"))

    import open3d  # noqa: F401  (imported up front so the first scene build does not pay for it)

    from equiperceiver.data.synthetic import (
        CameraSamplingConfig,
        Renderer,
        SynthConfig,
        make_scene,
        pinhole_intrinsics,
        sample_camera_set,
    )
    from equiperceiver.data.synthetic.dataset import SyntheticDataset
    from equiperceiver.data.synthetic.generate import photo_synth_config

    config = (
        photo_synth_config(height=height, width=width)
        if args.photo
        else SynthConfig(height=height, width=width)
    )
    k = pinhole_intrinsics(height=height, width=width, hfov_deg=60)
    shaded_s, geometry_s, build_s, count = 0.0, 0.0, 0.0, 0
    for s in range(args.scenes):
        t = time.perf_counter()
        renderer = Renderer(make_scene(config.room, seed=args.seed + s))
        build_s += time.perf_counter() - t
        rng = np.random.default_rng(s)
        shots = []  # (K, pose, exposure, vignetting)
        while len(shots) < args.views:
            cameras = sample_camera_set(
                renderer,
                intrinsics=k,
                height=height,
                width=width,
                num_extra=8,
                config=config.cameras if args.photo else CameraSamplingConfig(),
                rng=rng,
            )
            exposure = (
                cameras.exposure if cameras.exposure is not None else np.ones(len(cameras.cam_from_world))
            )
            shots.extend(
                zip(
                    cameras.intrinsics, cameras.cam_from_world, exposure, [cameras.vignetting] * len(exposure)
                )
            )
        shots = shots[: args.views]
        renderer.render(
            intrinsics=shots[0][0], cam_from_world=shots[0][1], height=height, width=width
        )  # warm-up
        t = time.perf_counter()
        for kk, pose, e, vig in shots:
            renderer.render(
                intrinsics=kk,
                cam_from_world=pose,
                height=height,
                width=width,
                exposure=float(e),
                vignetting=vig,
            )
        shaded_s += time.perf_counter() - t
        t = time.perf_counter()
        for kk, pose, _, _ in shots:
            renderer.render(intrinsics=kk, cam_from_world=pose, height=height, width=width, shade=False)
        geometry_s += time.perf_counter() - t
        count += len(shots)

    dataset = SyntheticDataset(config=config, num_scenes=args.items, seed=args.seed)
    t = time.perf_counter()
    for i in range(len(dataset)):
        dataset[i]
    sets_s = time.perf_counter() - t

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs")
    print(f"scene + Embree BVH build: {1000 * build_s / args.scenes:.0f} ms per scene")
    print(
        f"rendered views per second at {height}x{width}: {count / shaded_s:.1f} shaded (RGB + depth + "
        f"normals + mask, with shadows), {count / geometry_s:.1f} geometry only"
    )
    print(
        "SyntheticDataset end to end (new scene + camera sampling + 2 views per item): "
        f"{len(dataset) / sets_s:.2f} items/s"
    )
    if args.json:
        # report.py beside this script, also under `equiperceiver bench`
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from report import write_results

        columns = ["rooms", "size", "scene + BVH build (ms)", "shaded views/s", "geometry-only views/s"]
        columns.append("SyntheticDataset items/s")
        row = ["photo-like (--photo)" if args.photo else "plain (the default)", f"{height}x{width}"]
        row += [round(1000 * build_s / args.scenes), round(count / shaded_s, 1), round(count / geometry_s, 1)]
        write_results(
            args.json,
            title="Synthetic renderer (Open3D ray casting, procedural shading) and SyntheticDataset end "
            "to end",
            script=__file__,
            columns=columns,
            rows=[dict(zip(columns, [*row, round(len(dataset) / sets_s, 2)]))],
            threads="rendering in numpy and Open3D, torch not used",
            note="A shaded view is RGB, depth, normals and mask with shadow rays; an item builds a new "
            "scene, samples a camera pair and renders it.",
        )


if __name__ == "__main__":
    main()
