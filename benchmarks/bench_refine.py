"""The refinement's heavy steps at the photo's resolution: the fused ops against the PyTorch reference, same
inputs, same process.

One generated photo-like pair at 360x540 (``reconstruct``'s default 640-pixel longer side for a 3:2 photo is
427x640; 360x540 is the aerial sample's), the reference view's planes from a coarse depth 1.2x the truth
(:func:`~equiperceiver.stereo.refine.plane_depths`, as many as make one pixel of epipolar motion, at most
160): the ZNCC cost volume (against the pair's other view, and on the same planes against three partners of a
four-view capture of the same seed, the better two kept), its 4-path semi-global aggregation and the winning
plane, each timed alternately with its reference (noise hits both alike); the ratio is what counts. Also
prints the largest difference and the share of values that differ by more than 1e-3 (the costs' float32
rounding is bounded in tests/stereo/test_refine.py).

    python benchmarks/bench_refine.py [--repeats 3] [--json benchmarks/results/bench_refine.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

SIZE = (360, 540)


def main(argv=None) -> None:
    from _runs import alternately, fused_op_arguments, speed_columns
    from report import write_results

    from equiperceiver.data.synthetic.dataset import SyntheticDataset
    from equiperceiver.data.synthetic.generate import photo_synth_config
    from equiperceiver.stereo import matching
    from equiperceiver.stereo.refine import (
        RefineOptions,
        grey,
        kept_partners,
        partner_pixels,
        plane_depths,
        relative_pose,
    )

    args = fused_op_arguments(__doc__, 3, argv)
    v = SyntheticDataset(
        config=photo_synth_config(height=SIZE[0], width=SIZE[1]), num_scenes=1, sets_per_scene=1, seed=880_000
    )[0]
    options = RefineOptions()
    K, cam_from_world = v.intrinsics[:2].float(), v.cam_from_world[:2].float()
    src_from_ref = relative_pose(cam_from_world[0], cam_from_world[1])
    depths = plane_depths(v.depth[0].float() * 1.2, K[0], K[1], src_from_ref, SIZE, options)
    directions, translation = partner_pixels(K[0], K[1], src_from_ref, *SIZE)
    volume_inputs = [
        grey(v.images[0].float()),
        grey(v.images[1].float()),
        directions.float(),
        translation.float(),
        depths.float(),
    ]
    ops = torch.ops.equiperceiver
    fused_inputs = [volume_inputs[0], *([x] for x in volume_inputs[1:4]), volume_inputs[4]]
    costs = ops.plane_sweep_zncc(*fused_inputs, options.window, options.min_texture, 1)
    total = ops.sgm_aggregate(costs, options.p1, options.p2)
    inverse = (1.0 / depths).float()
    # the same reference view against three partners: per pixel and plane the mean of the better two
    four = SyntheticDataset(
        config=photo_synth_config(height=SIZE[0], width=SIZE[1], num_extra_views=2),
        num_scenes=1,
        sets_per_scene=1,
        seed=880_000,
    )[0]
    partners = [1, 2, 3]
    pixels = [
        partner_pixels(
            four.intrinsics[0],
            four.intrinsics[j],
            relative_pose(four.cam_from_world[0], four.cam_from_world[j]),
            *SIZE,
        )
        for j in partners
    ]
    multi_inputs = [
        grey(four.images[0].float()),
        [grey(four.images[j].float()) for j in partners],
        [d.float() for d, _ in pixels],
        [t.float() for _, t in pixels],
        depths.float(),
    ]
    keep = kept_partners(len(partners))

    steps = {
        "ZNCC cost volume": (
            lambda: ops.plane_sweep_zncc(*fused_inputs, options.window, options.min_texture, 1),
            lambda: matching.zncc_costs_reference(*volume_inputs, options.window, options.min_texture),
        ),
        f"ZNCC, {len(partners)} partners (mean of the better {keep})": (
            lambda: ops.plane_sweep_zncc(*multi_inputs, options.window, options.min_texture, keep),
            lambda: matching.multi_view_zncc_costs_reference(
                *multi_inputs, options.window, options.min_texture, keep
            ),
        ),
        "semi-global aggregation (4 paths)": (
            lambda: ops.sgm_aggregate(costs, options.p1, options.p2),
            lambda: matching.aggregate_reference(costs, options.p1, options.p2),
        ),
        "winning plane": (
            lambda: ops.sgm_winner(total, inverse, options.p1)[0],
            lambda: matching.winner_reference(total, depths.float(), options.p1)[0],
        ),
    }
    rows = []
    with torch.no_grad():
        for label, (fused, reference) in steps.items():
            delta = (fused() - reference()).abs()
            diff, flipped = float(delta.max()), float((delta > 1e-3).double().mean())
            fused_s, ref_s = alternately(fused, reference, args.repeats)
            rows.append(
                {
                    "step": label,
                    "volume": f"{SIZE[0]}x{SIZE[1]}x{len(depths)}",
                    **speed_columns(ref_s, fused_s),
                    "max difference": f"{diff:.1e}",
                    "share > 1e-3": f"{flipped:.1e}",
                }
            )
            print(" | ".join(str(x) for x in rows[-1].values()))
    if args.json:
        write_results(
            args.json,
            title=f"The refinement's steps on one generated pair at {SIZE[0]}x{SIZE[1]} (planes for a coarse "
            "depth 1.2x the truth): the fused ops against the PyTorch reference in the same process",
            script=__file__,
            columns=list(rows[0]),
            rows=rows,
            threads=torch.get_num_threads(),
            note="Costs are in [0, 1] and a few differ by up to 0.5, where a patch's standard deviation sits "
            "at the texture threshold and rounding puts it on either side (a cost or the untextured 0.5).",
        )


if __name__ == "__main__":
    main()
