"""Metrics shared by tasks."""

from equiperceiver.metrics.depth import DEPTH_METRICS, depth_metrics

__all__ = ["DEPTH_METRICS", "depth_metrics"]
