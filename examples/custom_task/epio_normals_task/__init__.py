"""Example equiperceiver task plugin: surface normals from two posed views."""

from epio_normals_task.task import TASK

__all__ = ["TASK"]
