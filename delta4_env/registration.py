"""The Gymnasium ids: every registered task on every simulated backend, at two agent rates.

For a task whose :attr:`~delta4_env.tasks.base.Task.env_id` is ``Delta4Track``:

============================  ==========================  ==================================
id                            backend                     agent rate
============================  ==========================  ==================================
``Delta4Track-v1``            PyBullet (the default)      1 kHz (the paper's control loop)
``Delta4Track-PyBullet-v1``   PyBullet                    1 kHz
``Delta4Track-MuJoCo-v1``     MuJoCo (the mujoco extra)   1 kHz
``Delta4Track-Analytic-v1``   the analytic model          1 kHz
``...-100Hz-v1``              each of the above           100 Hz (``frame_skip=10``)
============================  ==========================  ==================================

Every id has a vector entry point (:class:`delta4_env.vector.env.Delta4VectorEnv`, the batched
analytic kernel: ``gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")``
on the ``Analytic`` ids or with ``backend="analytic"``), so that a client that cannot pass
keyword arguments, or owns the word ``backend`` (TorchRL's
``GymEnv``), needs none. Each id declares ``max_episode_steps``: the agent steps of the task's
default episode (the circle's 10 s: 10,000 at 1 kHz, 1,000 at 100 Hz), equal to where the env
truncates itself. Version 1: the reward is bounded and never pays for ending early, the action
is the rig's authority and e, eps are observed in degrees (docs/environment.md); ``-v0`` ids
are gone (Gymnasium names their successor).
"""

from __future__ import annotations

import logging
import math

import gymnasium as gym

from delta4_env.tasks import TASKS, task_class

VERSION = 1
#: id infix -> backend name (the bare id is the default backend's).
BACKENDS: dict[str, str | None] = {
    "": None,
    "PyBullet": "pybullet",
    "MuJoCo": "mujoco",
    "Analytic": "analytic",
}
#: id suffix -> frame_skip (control periods per agent step at the 1 kHz control rate).
RATES: dict[str, int] = {"": 1, "100Hz": 10}
CONTROL_HZ = 1000.0


def env_id(base: str, backend: str = "", rate: str = "") -> str:
    """``Delta4Track`` + ``MuJoCo`` + ``100Hz`` -> ``Delta4Track-MuJoCo-100Hz-v1``."""
    parts = [base, *(p for p in (backend, rate) if p)]
    return f"{'-'.join(parts)}-v{VERSION}"


def register_all() -> tuple[str, ...]:
    """Register every task's ids (a broken plugin task is skipped with a warning)."""
    ids = []
    for name in TASKS.names():
        try:
            cls = task_class(name)
        except ValueError as exc:  # a broken plugin must not break delta4
            logging.getLogger(__name__).warning("task %r not registered: %s", name, exc)
            continue
        duration = cls.default_duration()
        for infix, backend in BACKENDS.items():
            for suffix, skip in RATES.items():
                env = env_id(cls.env_id, infix, suffix)
                kwargs = {"task": name, "frame_skip": skip}
                if backend is not None:
                    kwargs["backend"] = backend
                steps = None
                if duration is not None:
                    steps = math.ceil(round(duration * CONTROL_HZ) / skip)
                if env not in gym.registry:
                    gym.register(
                        id=env,
                        entry_point="delta4_env.env:Delta4Env",
                        vector_entry_point="delta4_env.vector.env:Delta4VectorEnv",
                        kwargs=kwargs,
                        max_episode_steps=steps,
                    )
                ids.append(env)
    return tuple(ids)
