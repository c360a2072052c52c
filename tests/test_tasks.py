"""The Task layer: Delta4Reach-v1 is a Task class and its registration, and the paper's laws
act on it unchanged (they track the task's q_ref)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import baselines
import delta4_env
from delta4_env.env import Delta4Env
from delta4_env.tasks import TASKS, task_class
from delta4_env.tasks.reach import ReachTask


def run_reach(controller: str, seed: int, backend: str = "pybullet", **options):
    """Roll ``controller`` over one Reach episode: per target, the error when its hold ends."""
    env = gym.make("delta4_env:Delta4Reach-v1", backend=backend, **options)
    policy = baselines.make(controller, dt=env.unwrapped.dt, description=env.unwrapped.description)
    obs, _ = env.reset(seed=seed)
    task = env.unwrapped.task
    finals = []
    try:
        done = False
        k = 0
        while not done:
            obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
            k += 1
            done = terminated or truncated
            assert not terminated, info.get("termination_reason")
            if k % task.segment_steps == 0:
                finals.append((info["position_error_m"], info["theta_error_rad"], info["reached"]))
    finally:
        env.close()
    return task, finals


def test_every_registered_task_has_a_gymnasium_id():
    bases = {task_class(n).env_id for n in TASKS.names()}
    assert {i.split("-")[0] for i in delta4_env.ENV_IDS} == bases
    assert len(delta4_env.ENV_IDS) == 8 * len(bases)  # 4 backend variants x 2 agent rates
    assert {"Delta4Track-v1", "Delta4Reach-v1"} <= set(delta4_env.ENV_IDS)


@pytest.mark.parametrize("controller", ["ssmc", "pid"])
def test_a_classical_law_reaches_every_target(controller: str):
    task, finals = run_reach(controller, seed=3)
    assert len(finals) == task.targets
    worst_mm = max(f[0] for f in finals) * 1e3
    worst_deg = max(abs(f[1]) for f in finals) * 180 / math.pi
    print(f"{controller}: worst final error {worst_mm:.3f} mm, {worst_deg:.3f} deg")
    assert all(f[2] for f in finals), finals  # within the tolerance (2 mm, 2 deg) at every target


def test_reach_draws_its_targets_from_the_seed():
    env = gym.make("delta4_env:Delta4Reach-v1", backend="analytic")
    try:
        env.reset(seed=0)
        a = env.unwrapped.task.waypoints.copy()
        env.reset(seed=0)
        b = env.unwrapped.task.waypoints.copy()
        env.reset(seed=1)
        c = env.unwrapped.task.waypoints.copy()
    finally:
        env.close()
    np.testing.assert_array_equal(a, b)
    assert np.max(np.abs(a - c)) > 1e-3
    box = ReachTask(env.unwrapped.description, 1e-3).workspace
    assert np.all((a >= box[:, 0]) & (a <= box[:, 1]))


def test_reach_carries_its_payload_unless_told_otherwise():
    desc_payload = Delta4Env("reach", backend="analytic").description.payload_mass
    with_default = Delta4Env("reach", backend="analytic")
    none = Delta4Env("reach", backend="analytic", payload=0.0)
    heavy = Delta4Env("reach", backend="analytic", payload=0.12)
    try:
        assert with_default.plant.description.payload_mass == pytest.approx(desc_payload + 0.05)
        assert none.plant.description.payload_mass == pytest.approx(desc_payload)
        assert heavy.plant.description.payload_mass == pytest.approx(desc_payload + 0.12)
    finally:
        for e in (with_default, none, heavy):
            e.close()


@pytest.mark.parametrize(
    ("options", "error", "match"),
    [
        ({"targets": 0}, ValueError, "targets"),
        ({"move_time": -1.0}, ValueError, "move_time"),
        ({"workspace": ((0, 1),)}, ValueError, "workspace"),
        ({"position_weight": math.nan}, ValueError, "position"),
        ({"no_such_option": 1}, TypeError, "no_such_option"),
    ],
)
def test_bad_task_options_are_refused(options, error, match):
    with pytest.raises(error, match=match):
        Delta4Env("reach", backend="analytic", **options)


def test_an_unknown_task_lists_the_registered_ones():
    with pytest.raises(ValueError, match="unknown task 'fly'; valid: track, reach"):
        Delta4Env("fly")
