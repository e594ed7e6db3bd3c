"""Depth from a real rectified stereo pair with ground truth: Middlebury 2014 "Motorcycle" (quarter size,
741x500, shipped with scikit-image: ``skimage.data.stereo_motorcycle()``) through the public API.

Rows: the shipped stereo models (``equiperceiver.load(NAME).predict_depth`` on the two posed views, the
right view as the left's only partner; refined with the default 11x11 ZNCC window, with a 5x5 one, and the
model alone: :data:`VARIANTS`), OpenCV's semi-global matcher (``cv2.StereoSGBM``, the optional
``bench`` extra: ``pip install 'equiperceiver[bench]'``; parameters in :data:`SGBM`, its holes filled with
its own median depth) and a constant at the shipped EPIO's training median depth. All are scored on the
same pixels (finite ground-truth disparity, depth within the models' 0.25-10 m): abs_rel raw and
median-scaled, δ<1.25, the fraction of pixels more than 2 px of disparity off, and seconds per pair
(loading excluded; the models' first call after loading is a warm-up, not timed). The models' float32
world-frame drift (the same pair in a random SE(3) world frame) is reported as the median and maximum over
every pixel of ``|d_moved - d| / d``. Writes a side-by-side PNG (``--out``).

The cameras are the data set's calibration (``CALIBRATION``): ``Z = f B / (d + doffs)``, the right camera's
principal point ``doffs`` pixels to the right of the left's, the right camera ``B`` metres along the left's
x axis. ``K`` is shifted by half a pixel to this project's convention (pixel centres at +0.5).

    python benchmarks/real_stereo.py --out /tmp/real_stereo
    python benchmarks/real_stereo.py --out /tmp/real_stereo --json benchmarks/results/real_stereo.json
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

#: focal length and principal point (pixels), right principal point offset (pixels), baseline (metres)
CALIBRATION = {"f": 994.978, "cx": 311.193, "cy": 254.877, "doffs": 31.086, "baseline": 0.193001}
#: OpenCV SGBM (the issue's settings: block 5, 96 disparities; P1/P2 as OpenCV's sample for 3 channels)
SGBM = {
    "minDisparity": 0,
    "numDisparities": 96,
    "blockSize": 5,
    "P1": 8 * 3 * 25,
    "P2": 32 * 3 * 25,
    "uniquenessRatio": 10,
    "speckleWindowSize": 100,
    "speckleRange": 2,
    "disp12MaxDiff": 1,
}
MODELS = ["pretrained:stereo-epio", "pretrained:stereo-define-ccj"]
DEPTH_RANGE = (0.25, 10.0)
#: each model's rows: label suffix, refine, the refinement's ZNCC window (None: the default)
VARIANTS = [("", True, None), (", refine window 5", True, 5), (", model alone (refine=False)", False, None)]


def predict_kwargs(refine: bool, window: int | None) -> dict:
    from equiperceiver.stereo.refine import refine_options

    return {"refine": refine, "refine_options": refine_options(window) if refine else None}


def motorcycle():
    """``(left, right)`` uint8 ``(500, 741, 3)``, GT depth ``(500, 741)`` in metres (NaN: none),
    ``K (2, 3, 3)``, ``world_from_cam (2, 4, 4)`` (the left camera at the origin)."""
    from skimage.data import stereo_motorcycle

    left, right, disparity = stereo_motorcycle()
    c = CALIBRATION
    gt = c["f"] * c["baseline"] / (disparity.astype(np.float64) + c["doffs"])
    K = np.array([[[c["f"], 0, c["cx"] + 0.5], [0, c["f"], c["cy"] + 0.5], [0, 0, 1]]] * 2)
    K[1, 0, 2] += c["doffs"]
    world_from_cam = np.stack([np.eye(4), np.eye(4)])
    world_from_cam[1, 0, 3] = c["baseline"]
    return left, right, gt, K, world_from_cam


def disparity_of(depth: np.ndarray) -> np.ndarray:
    c = CALIBRATION
    return c["f"] * c["baseline"] / depth - c["doffs"]


def scores(depth: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> dict:
    d, g = depth[valid], gt[valid]
    scaled = d * np.median(g) / np.median(d)
    ratio = np.maximum(d / g, g / d)
    return {
        "abs_rel": float(np.mean(np.abs(d - g) / g)),
        "abs_rel_median_scaled": float(np.mean(np.abs(scaled - g) / g)),
        "a1": float(np.mean(ratio < 1.25)),
        "bad2": float(np.mean(np.abs(disparity_of(d) - disparity_of(g)) > 2.0)),
        "pred_over_gt": float(np.median(d / g)),
    }


def sgbm_depth(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    import cv2

    matcher = cv2.StereoSGBM_create(**SGBM, mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
    disparity = matcher.compute(left[..., ::-1].copy(), right[..., ::-1].copy()).astype(np.float64) / 16.0
    c = CALIBRATION
    depth = np.where(disparity > 0, c["f"] * c["baseline"] / (disparity + c["doffs"]), np.nan)
    return np.where(np.isfinite(depth), depth, np.nanmedian(depth))


def random_world(world_from_cam: np.ndarray, seed: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    new_from_old = np.eye(4)
    new_from_old[:3, :3] = Rotation.random(random_state=seed).as_matrix()
    new_from_old[:3, 3] = rng.normal(size=3)
    return new_from_old @ world_from_cam


def run_model(name: str, left, right, K, world_from_cam, *, repeats: int, drift: bool, **kwargs) -> dict:
    """``kwargs``: :func:`predict_kwargs`."""
    import equiperceiver

    predictor = equiperceiver.load(name, device="cpu")
    images = np.stack([left, right])
    pairs = [(0, 1)]
    predictor.predict_depth(images, K, world_from_cam, pairs=pairs, **kwargs)  # warm-up (build, caches)
    seconds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        pred = predictor.predict_depth(images, K, world_from_cam, pairs=pairs, **kwargs)
        seconds.append(time.perf_counter() - t0)
    depth = np.asarray(pred.depth[0], dtype=np.float64)
    median = float(predictor.saved["train_statistics"]["median_depth"])
    out = {"depth": depth, "seconds": min(seconds), "median_depth": median}
    if drift:
        moved = predictor.predict_depth(
            images, K, random_world(world_from_cam, seed=0), pairs=pairs, **kwargs
        )
        change = np.abs(np.asarray(moved.depth[0], dtype=np.float64) - depth) / depth
        out["drift_median"], out["drift_max"] = float(np.median(change)), float(change.max())
    return out


def generated(models: list[str], count: int, size=(384, 512)) -> list[dict]:
    """abs_rel raw and median-scaled over ``count`` held-out generated photo-like pairs at ``size`` (not the
    training size; seed 900000, no training set uses it): each model in each of :data:`VARIANTS`, and the
    constant at the first model's training median, on the same pixels."""
    import torch

    import equiperceiver
    from equiperceiver.data.synthetic.dataset import SyntheticDataset
    from equiperceiver.data.synthetic.generate import photo_synth_config

    data = SyntheticDataset(
        config=photo_synth_config(height=size[0], width=size[1]),
        num_scenes=count,
        sets_per_scene=1,
        seed=900_000,
    )
    samples = [data[i] for i in range(len(data))]
    targets = []  # (GT depth, valid) of both views of every pair, in the order predictions are scored
    for v in samples:
        for k in range(2):
            gt = v.depth[k].double().numpy()
            targets.append((gt, v.mask[k].numpy() & (gt > DEPTH_RANGE[0]) & (gt < DEPTH_RANGE[1])))
    results, median = {}, None
    for name in models:
        predictor = equiperceiver.load(name, device="cpu")
        median = median if median is not None else float(predictor.saved["train_statistics"]["median_depth"])
        for suffix, refine, window in VARIANTS:
            label = name + suffix
            depths = []
            for v in samples:
                world_from_cam = torch.linalg.inv(v.cam_from_world[:2].double()).numpy()
                images = v.images[:2].permute(0, 2, 3, 1).numpy()
                pred = predictor.predict_depth(
                    images,
                    v.intrinsics[:2].numpy(),
                    world_from_cam,
                    pairs=[(0, 1)],
                    **predict_kwargs(refine, window),
                )
                depths += [np.asarray(pred.depth[k], dtype=np.float64) for k in range(2)]
            results[label] = [scores(d, gt, valid) for d, (gt, valid) in zip(depths, targets)]
    per = [scores(np.full_like(gt, median), gt, valid) for gt, valid in targets]
    results[f"constant ({median:.2f} m)"] = per
    const = np.mean([r["abs_rel"] for r in per]), np.mean([r["abs_rel_median_scaled"] for r in per])
    rows = []
    for label, per in results.items():
        raw = float(np.mean([r["abs_rel"] for r in per]))
        scaled = float(np.mean([r["abs_rel_median_scaled"] for r in per]))
        rows.append(
            {
                "method": label,
                "abs_rel": round(raw, 3),
                "abs_rel / constant's": f"{raw / const[0]:.2f}x",
                "abs_rel median-scaled": round(scaled, 3),
                "median-scaled / constant's": f"{scaled / const[1]:.2f}x",
            }
        )
    return rows


def colour(depth: np.ndarray, lo: float, hi: float) -> np.ndarray:
    import matplotlib

    t = (1.0 / np.clip(depth, lo, hi) - 1.0 / hi) / (1.0 / lo - 1.0 / hi)  # near = bright
    rgb = matplotlib.colormaps["turbo"](np.nan_to_num(t, nan=0.0))[..., :3]
    rgb[~np.isfinite(depth)] = 0.0
    return (rgb * 255).astype(np.uint8)


def write_picture(path: Path, left: np.ndarray, panels: dict) -> None:
    from PIL import Image, ImageDraw

    gt = panels["ground truth"]
    lo, hi = np.nanpercentile(gt, 1), np.nanpercentile(gt, 99)
    tiles = [("left image", left)] + [(k, colour(v, lo, hi)) for k, v in panels.items()]
    h, w = left.shape[:2]
    cols = 3
    rows = (len(tiles) + cols - 1) // cols
    canvas = Image.new("RGB", (cols * w, rows * (h + 24)), "white")
    draw = ImageDraw.Draw(canvas)
    for i, (label, tile) in enumerate(tiles):
        x, y = (i % cols) * w, (i // cols) * (h + 24)
        canvas.paste(Image.fromarray(tile), (x, y + 24))
        draw.text((x + 6, y + 6), label, fill="black")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    canvas.save(tmp, format="PNG")
    tmp.replace(path)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", default="runs/real_stereo", help="folder for the side-by-side PNG")
    parser.add_argument("--models", nargs="+", default=MODELS, help="checkpoints or pretrained:NAME")
    parser.add_argument("--repeats", type=int, default=2, help="timed calls per method (the fastest counts)")
    parser.add_argument("--no-sgbm", action="store_true", help="leave out OpenCV's matcher")
    parser.add_argument("--generated", type=int, default=8, help="held-out generated 384x512 pairs (0: none)")
    from report import add_json_argument, write_results

    add_json_argument(parser)
    args = parser.parse_args(argv)

    left, right, gt, K, world_from_cam = motorcycle()
    valid = np.isfinite(gt) & (gt > DEPTH_RANGE[0]) & (gt < DEPTH_RANGE[1])
    rows, panels = [], {"ground truth": np.where(valid, gt, np.nan)}
    median = None
    for name in args.models:
        for suffix, refine, window in VARIANTS:
            r = run_model(
                name,
                left,
                right,
                K,
                world_from_cam,
                repeats=args.repeats,
                drift=True,
                **predict_kwargs(refine, window),
            )
            median = median if median is not None else r["median_depth"]
            label = name + suffix
            drift = f"{r['drift_median']:.1e} / {r['drift_max']:.1e}"
            rows.append(
                {"method": label, **scores(r["depth"], gt, valid), "seconds": r["seconds"], "drift": drift}
            )
            panels[label.removeprefix("pretrained:")] = r["depth"]
    if not args.no_sgbm:
        t0 = time.perf_counter()
        for _ in range(args.repeats):
            depth = sgbm_depth(left, right)
        seconds = (time.perf_counter() - t0) / args.repeats
        rows.append(
            {
                "method": "OpenCV StereoSGBM (3-way, block 5, 96 disparities)",
                **scores(depth, gt, valid),
                "seconds": seconds,
                "drift": None,
            }
        )
        panels["OpenCV SGBM"] = depth
    if median is not None:
        constant = np.full_like(gt, median)
        rows.append(
            {
                "method": f"constant ({median:.2f} m, the EPIO training median)",
                **scores(constant, gt, valid),
                "seconds": None,
                "drift": None,
            }
        )
    header = [
        "method",
        "abs_rel",
        "abs_rel median-scaled",
        "δ<1.25",
        ">2 px",
        "pred/GT",
        "s / pair",
        "float32 frame drift (median / max)",
    ]
    keys = ["method", "abs_rel", "abs_rel_median_scaled", "a1", "bad2", "pred_over_gt", "seconds", "drift"]
    table = [
        {h: (round(r[k], 3) if isinstance(r[k], float) else r[k]) for h, k in zip(header, keys)} for r in rows
    ]
    print(f"Motorcycle (Middlebury 2014, 741x500), {int(valid.sum())} pixels with ground truth")
    print("| " + " | ".join(header) + " |")
    for r in table:
        print("| " + " | ".join("—" if v is None else str(v) for v in r.values()) + " |")
    picture = Path(args.out) / "motorcycle.png"
    write_picture(picture, left, panels)
    print(f"picture: {picture}")
    gen_rows = generated(args.models, args.generated) if args.generated else []
    if gen_rows:
        print(f"Held-out generated photo-like pairs at 384x512, {args.generated} pairs (both views)")
        print("| " + " | ".join(gen_rows[0]) + " |")
        for r in gen_rows:
            print("| " + " | ".join(str(v) for v in r.values()) + " |")
    if args.json:
        import torch

        if gen_rows:
            write_results(
                Path(args.json).with_name(f"{Path(args.json).stem}_generated.json"),
                title=f"Depth of {args.generated} held-out generated photo-like pairs at 384x512 (not the "
                "training size; seed 900000) through the public API, with and without the refinement, "
                "against the constant on the same pixels",
                script=__file__,
                columns=list(gen_rows[0]),
                rows=gen_rows,
                threads=torch.get_num_threads(),
            )
        write_results(
            args.json,
            title="Depth from the real rectified pair Middlebury 2014 Motorcycle (741x500, "
            "skimage.data.stereo_motorcycle) through the public API, scored on the pixels with ground truth",
            script=__file__,
            columns=header,
            rows=table,
            threads=torch.get_num_threads(),
            note="s / pair excludes loading; the models' drift is |d(random world frame) - d| / d over every "
            "pixel.",
        )


if __name__ == "__main__":
    main()
