"""The non-stereo checkpoints shipped in the package: each loads by name into its task and beats the task's
reference predictor on held-out data it never saw (scenes or shapes from another seed than training and
the shipped evaluation), in the dataset's frame and in random world frames alike."""

from __future__ import annotations

import pytest

from equiperceiver.train.runner import evaluate_trained
from equiperceiver.train.trained import load_trained

# name -> (task, overrides: a small held-out set from a fresh seed, {metric: (lower is better, margin)});
# novel view: these 48 images are documented (docs/tasks.md) and measured at 0.293 vs 0.389,
# 0.75x the constant; 0.80x stays below the 0.84x / 0.93x of a model that had memorised its 120 training sets;
# pose: the default's refined pose, at most half the mean input camera's median errors
SHIPPED = {
    "pretrained:novel-view-epio": (
        "novel_view_depth",
        ["task.data.eval_scenes=24", "task.data.eval_sets_per_scene=2", "task.data.eval_seed=770000"],
        {"abs_rel": (True, 0.80)},
    ),
    "pretrained:pose-epio": (
        "pose",
        ["task.data.eval_scenes=12", "task.data.eval_sets_per_scene=2", "task.data.eval_seed=770000"],
        {"rotation_error_deg_median": (True, 0.5), "translation_error_median": (True, 0.5)},
    ),
    "pretrained:pointcloud-field-epio": (
        "pointcloud_field",
        ["task.data.eval_shapes=8", "task.data.eval_seed=770000"],
        {"iou": (False, 0.15), "chamfer_l1": (True, 0.6)},
    ),
}


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_task_model_beats_its_reference(name, tmp_path):
    task, overrides, checks = SHIPPED[name]
    trained = load_trained(name, overrides=[*overrides, "eval.random_frames=1", "eval.previews=0"])
    assert trained.spec.name == task
    metrics = evaluate_trained(trained, out_dir=tmp_path, progress=False, device="cpu")
    ref = metrics["reference"]
    for key, (lower, margin) in checks.items():
        for frame in ("dataset", "random_se3"):
            ours = metrics[frame][key]
            if lower:
                assert ours < margin * ref[key], (frame, key, ours, ref[key])
            else:
                assert ours > ref[key] + margin, (frame, key, ours, ref[key])
        assert metrics["random_se3"][key] == pytest.approx(metrics["dataset"][key], rel=1e-3, abs=1e-4)
