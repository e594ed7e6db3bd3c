"""Wide-baseline stereo depth (the paper's main task): two posed images in, metric depth per pixel out."""

from .task import TASK

__all__ = ["TASK"]
