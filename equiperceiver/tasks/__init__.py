"""Tasks: the interface a task implements (:class:`Task`, :class:`TaskSpec`, the shared batch keys
:class:`Batch`) and the registry that finds them. Helpers for task authors are in
:mod:`equiperceiver.tasks.toolkit`.

The core never imports a task by name: tasks are found by folder (``tasks/NAME/task.py``) or through
the ``equiperceiver.tasks`` entry-point group, each giving a :class:`TaskSpec`.
"""

from equiperceiver.tasks.interface import Batch, Task, TaskSpec
from equiperceiver.tasks.registry import (
    TaskLoadError,
    check_task_class,
    discover_tasks,
    load_registered_task,
    load_task,
)

__all__ = [
    "Batch",
    "Task",
    "TaskLoadError",
    "TaskSpec",
    "check_task_class",
    "discover_tasks",
    "load_registered_task",
    "load_task",
]
