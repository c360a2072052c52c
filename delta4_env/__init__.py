"""delta4_env: a 4-DOF parallel robot (Par4/Quattro) as Gymnasium environments.

Importing it registers one Gymnasium id per registered task (entry points of the group
``delta4.tasks``): ``Delta4Track-v0`` (the paper's trajectory tracking) and ``Delta4Reach-v0``
(point-to-point moves with a payload), all served by :class:`delta4_env.env.Delta4Env`:

>>> import gymnasium as gym
>>> env = gym.make("delta4_env:Delta4Track-v0")  # doctest: +SKIP
"""

from __future__ import annotations

import logging

import gymnasium as gym

from delta4_env.tasks import TASKS, task_class

logging.getLogger(__name__).addHandler(logging.NullHandler())


def _register_tasks() -> tuple[str, ...]:
    ids = []
    for name in TASKS.names():
        try:
            env_id = task_class(name).env_id
        except ValueError as exc:  # a broken plugin must not break delta4
            logging.getLogger(__name__).warning("task %r not registered: %s", name, exc)
            continue
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point="delta4_env.env:Delta4Env", kwargs={"task": name})
        ids.append(env_id)
    return tuple(ids)


#: The Gymnasium ids of every registered task (tests parametrize over it).
ENV_IDS = _register_tasks()

__version__ = "0.1.0"
__all__ = ["ENV_IDS", "__version__"]
