"""Task plugins: the interface a task implements and the registry that finds tasks.

The core never imports a task by name: tasks are found by folder (``tasks/NAME/task.py``) or through
the ``equiperceiver.tasks`` entry-point group, each giving a :class:`TaskSpec`.
"""

from equiperceiver.tasks.registry import TaskLoadError, discover_tasks, load_registered_task, load_task
from equiperceiver.tasks.interface import Task, TaskSpec

__all__ = ["Task", "TaskLoadError", "TaskSpec", "discover_tasks", "load_registered_task", "load_task"]
