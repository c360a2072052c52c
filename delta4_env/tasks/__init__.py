"""Tasks by name, from the entry-point group ``delta4.tasks`` (see :mod:`.base`).

Each registered task becomes a Gymnasium id (:attr:`Task.env_id`) when :mod:`delta4_env` is
imported: ``track`` is ``Delta4Track-v1``, ``reach`` is ``Delta4Reach-v1``.
"""

from __future__ import annotations

from typing import Any

from delta4_env.description import RobotDescription
from delta4_env.plugins import Registry
from delta4_env.tasks.base import Task

DEFAULT_TASK = "track"
TASKS = Registry("delta4.tasks", "task", first=(DEFAULT_TASK,))


def task_class(name: str) -> type[Task]:
    """The registered Task subclass ``name``; ValueError listing the valid ones if unknown."""
    cls = TASKS.load(name)
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise ValueError(f"task {name!r} is registered as {cls!r}, not a Task subclass")
    return cls


def make_task(task: str | Task, description: RobotDescription, dt: float, **options: Any) -> Task:
    """A task by name (``options`` are its keyword arguments), or ``task`` itself."""
    if isinstance(task, Task):
        if options:
            raise TypeError(f"options {sorted(options)} given with a ready Task instance")
        return task
    return task_class(task)(description, dt, **options)


__all__ = ["DEFAULT_TASK", "TASKS", "Task", "make_task", "task_class"]
