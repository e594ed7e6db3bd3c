"""Pose of an unposed image from N posed views (SE(3)-equivariant output)."""

from .task import TASK

__all__ = ["TASK"]
