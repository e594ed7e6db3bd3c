"""Metrics shared by tasks."""

from equiperceiver.metrics.averages import mean_metrics
from equiperceiver.metrics.depth_metrics import DEPTH_METRICS, depth_metrics
from equiperceiver.metrics.pose import POSE_METRICS, pose_errors, rotation_error_deg, summarize_pose_errors

__all__ = [
    "DEPTH_METRICS",
    "POSE_METRICS",
    "depth_metrics",
    "mean_metrics",
    "pose_errors",
    "rotation_error_deg",
    "summarize_pose_errors",
]
