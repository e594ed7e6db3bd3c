"""Point-cloud field: an oriented point cloud of a shape in, its occupancy at 3D query points out."""

from .task import TASK

__all__ = ["TASK"]
