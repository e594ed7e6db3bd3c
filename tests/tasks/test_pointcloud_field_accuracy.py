"""Point-cloud field accuracy on a fixed tiny problem: 120 training steps of the smoke model (16 shapes) beat
the centroid-ball reference on 4 held-out shapes by the issue's margins (IoU + 0.15, Chamfer <= 0.6x), in the
dataset frame and in random frames alike."""

import json
from pathlib import Path

from equiperceiver.train.runner import run_task

ROOT = Path(__file__).resolve().parents[2]


def test_training_120_steps_beats_the_centroid_ball(tmp_path):
    run = run_task(
        ROOT / "tasks" / "pointcloud_field",
        preset="smoke",
        overrides=[
            "train.steps=120",
            "train.batch_size=4",
            "train.lr=3e-3",
            "train.seed=0",
            "task.data.train_shapes=16",
            "task.data.eval_shapes=4",
            "task.grid=16",
        ],
        out_dir=tmp_path / "run",
        progress=False,
    )
    metrics = json.loads((run / "metrics.json").read_text())
    model, moved, ball = metrics["dataset"], metrics["random_se3"], metrics["reference"]
    assert model["iou"] > ball["iou"] + 0.15, (model, ball)
    assert model["chamfer_l1"] < 0.6 * ball["chamfer_l1"], (model, ball)
    assert abs(moved["iou"] - model["iou"]) < 1e-3
