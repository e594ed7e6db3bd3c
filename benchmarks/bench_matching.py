"""The model's plane-sweep matching costs without a gradient: the fused op against the PyTorch code, same
inputs, same process.

The queries are every pixel ray of both views of one pair at the shipped stereo models' sizes (their training
size 192x256 times 0.5, 0.75 and 1), features at 1/4 of that, 32 channels, 32 depths
(:class:`~equiperceiver.model.matching.PlaneSweepCost` as the stereo preset builds it). The two are timed
alternately (noise hits both alike); the ratio is what counts. Also prints the largest difference.

    python benchmarks/bench_matching.py [--repeats 5] [--json benchmarks/results/bench_matching.json]
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parent))

SCALES = (0.5, 0.75, 1.0)
BASE = (192, 256)


def inputs(height: int, width: int, generator: torch.Generator):
    """A pair 0.3 m apart, 10 deg of yaw between them; every pixel ray of both views as queries."""
    from equiperceiver.geometry.cameras import pixel_rays
    from equiperceiver.model.matching import MatchingContext

    f = 0.9 * width
    K = torch.tensor([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]]).expand(1, 2, 3, 3).contiguous()
    cam_from_world = torch.eye(4).repeat(1, 2, 1, 1)
    yaw = torch.tensor(0.17)
    cam_from_world[0, 1, :3, :3] = torch.tensor(
        [[yaw.cos(), 0, yaw.sin()], [0, 1, 0], [-yaw.sin(), 0, yaw.cos()]]
    )
    cam_from_world[0, 1, 0, 3] = -0.3
    features = F.normalize(torch.randn(1, 2, 32, height // 4, width // 4, generator=generator), dim=2)
    rays, centres = pixel_rays(K, cam_from_world, height, width, stride=1)  # (1, 2, H, W, 3), (1, 2, 3)
    directions = rays.flatten(1, 3).contiguous()
    origins = centres[:, :, None, None, :].expand(1, 2, height, width, 3).flatten(1, 3).contiguous()
    return MatchingContext(features, K, cam_from_world, (height, width)), origins, directions


def main(argv=None) -> None:
    from _runs import alternately, fused_op_arguments, speed_columns
    from report import write_results

    from equiperceiver.model.matching import PlaneSweepCost

    args = fused_op_arguments(__doc__, 5, argv)
    cost = PlaneSweepCost(hypotheses=32, min_depth=0.25, max_depth=10.0)
    gen = torch.Generator().manual_seed(0)
    rows = []
    with torch.no_grad():
        for scale in SCALES:
            h, w = (int(round(s * scale / 8)) * 8 for s in BASE)
            context, origins, directions = inputs(h, w, gen)
            fused_out = cost(context, origins, directions)

            def reference():
                return cost.reference(context, origins, directions)

            diff = float((reference() - fused_out).abs().max())
            fused_s, ref_s = alternately(lambda: cost(context, origins, directions), reference, args.repeats)
            rows.append(
                {
                    "model size": f"{h}x{w}",
                    "queries": origins.shape[1],
                    **speed_columns(ref_s, fused_s),
                    "max difference": f"{diff:.1e}",
                }
            )
            print(" | ".join(str(v) for v in rows[-1].values()))
    if args.json:
        write_results(
            args.json,
            title="The model's plane-sweep matching costs without a gradient (every ray of a pair, 32 "
            "depths, 32-channel features at 1/4 size): the fused op against the PyTorch code in the same "
            "process",
            script=__file__,
            columns=list(rows[0]),
            rows=rows,
            threads=torch.get_num_threads(),
        )


if __name__ == "__main__":
    main()
