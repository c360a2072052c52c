"""The backend contract (delta4_env/backends/base.py), checked on every registered backend.

Parametrized over :data:`delta4_env.backends.BACKENDS` (entry points of ``delta4.backends``):
a backend added by a package, or by delta4 later, is checked by the same tests with no edit
here. Simulated backends get every check; a real robot (``simulated = False``: the serial
backend, run against ``delta4 hil`` on a pseudo-terminal) gets those that apply to hardware.

Checks: same seed bit-identical; different seeds differ where the preset draws anything (the
ripple phases of paper-rig: the regression test of the analytic backend that read its plant
once); reset places the given state; friction, ripple, an external force and a payload each
have a measured effect, in the physical direction; close twice is a no-op; bad torques are
refused before anything is stepped; the plant is read-only; unknown options are refused.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from collections.abc import Iterator

import numpy as np
import pytest

from delta4_env import description, kinematics, presets
from delta4_env.backends import BACKENDS, Backend, ExternalForce, PlantConfig, make_backend
from delta4_env.backends.registry import backend_class
from delta4_env.env import Delta4TrackEnv

DESC = description.load()
DT = 1e-3
HOME = np.asarray(DESC.home_pose, dtype=float)
POSE = np.array([0.03, -0.02, -0.52, 0.05])  # a reachable pose off the symmetric one
NAMES = BACKENDS.names()
SIMULATED = [n for n in NAMES if backend_class(n).simulated]
HARDWARE = [n for n in NAMES if not backend_class(n).simulated]


def _gravity_hold(plant: PlantConfig, q: np.ndarray, pose: np.ndarray) -> np.ndarray:
    from delta4_env.backends.analytic import gravity_torque

    return gravity_torque(plant.description, q, pose)


@pytest.fixture(scope="module")
def hil_port() -> Iterator[str]:
    """``delta4 hil`` (the MCU emulator, PyBullet plant) on a pseudo-terminal; its device path."""
    cmd = [sys.executable, "-m", "delta4_env.cli.main", "hil", "--watchdog-periods", "50"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        line = proc.stdout.readline() if proc.stdout else ""
        assert line.startswith("device: "), f"delta4 hil printed {line!r}"
        yield line.split(": ", 1)[1].strip()
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def _make(name: str, plant: PlantConfig, request: pytest.FixtureRequest, **options) -> Backend:
    if backend_class(name).simulated:
        return make_backend(name, plant, DT, **options)
    port = request.getfixturevalue("hil_port")
    options.setdefault("clear_estop", True)
    return make_backend(f"{name}:{port}", plant, DT, **options)


def _rollout(be: Backend, q0: np.ndarray, torques: np.ndarray, plant=None) -> np.ndarray:
    be.reset(q0, np.zeros(4), POSE, plant=plant)
    out = []
    for tau in torques:
        be.step(tau)
        out.append(np.concatenate(be.joint_state()))
    return np.array(out)


# ---- determinism and the seed ------------------------------------------------------------------


def _episode(backend: str, seed: int, steps: int = 150) -> np.ndarray:
    import baselines

    env = Delta4TrackEnv(backend=backend, duration=steps * DT, disturbance="paper-rig")
    try:
        policy = baselines.make("ssmc", dt=env.dt, description=env.description)
        obs, _ = env.reset(seed=seed)
        rows = [obs]
        for _ in range(steps):
            obs, *_ = env.step(policy.predict(obs)[0])
            rows.append(obs)
        return np.array(rows)
    finally:
        env.close()


@pytest.mark.parametrize("name", SIMULATED)
def test_same_seed_gives_the_same_episode_bit_for_bit(name: str) -> None:
    np.testing.assert_array_equal(_episode(name, 7), _episode(name, 7))


@pytest.mark.parametrize("name", SIMULATED)
def test_different_seeds_differ_where_the_preset_draws(name: str) -> None:
    """paper-rig draws each motor's ripple phase from the episode seed: the seed must reach the
    backend's plant (the analytic backend once read its plant at construction only)."""
    a, b = _episode(name, 0), _episode(name, 1)
    assert np.max(np.abs(a - b)) > 1e-6


# ---- reset -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", SIMULATED)
def test_reset_places_the_given_state(name: str, request: pytest.FixtureRequest) -> None:
    plant = PlantConfig(DESC)
    be = _make(name, plant, request)
    try:
        q = kinematics.inverse(DESC, POSE)
        x_dot = np.array([0.05, -0.03, 0.02, 0.1])
        dq = kinematics.joint_velocities(DESC, POSE, x_dot, q)
        be.reset(q, dq, POSE)
        q_read, dq_read = be.joint_state()
        np.testing.assert_allclose(q_read, q, atol=1e-9)
        np.testing.assert_allclose(dq_read, dq, atol=1e-9)
        np.testing.assert_allclose(be.platform_pose(), POSE, atol=1e-6)
        gap = be.closure_error()
        assert gap is None or gap < 1e-6
        # a second reset elsewhere: nothing of the first episode is left
        be.reset(kinematics.inverse(DESC, HOME), np.zeros(4), HOME)
        np.testing.assert_allclose(be.joint_state()[0], kinematics.inverse(DESC, HOME), atol=1e-9)
        np.testing.assert_allclose(be.joint_state()[1], 0.0, atol=1e-9)
    finally:
        be.close()


@pytest.mark.parametrize("name", HARDWARE)
def test_reset_brings_the_robot_to_the_start(name: str, request: pytest.FixtureRequest) -> None:
    """A real robot cannot be placed: reset drives it there (within its reset tolerance)."""
    be = _make(name, PlantConfig(DESC), request)
    try:
        q = kinematics.inverse(DESC, POSE)
        be.reset(q, np.zeros(4), POSE)
        np.testing.assert_allclose(be.joint_state()[0], q, atol=0.05)
    finally:
        be.close()


@pytest.mark.parametrize("name", NAMES)
def test_reset_refuses_bad_states(name: str, request: pytest.FixtureRequest) -> None:
    be = _make(name, PlantConfig(DESC), request)
    try:
        q = kinematics.inverse(DESC, POSE)
        for bad, match in (
            ((np.zeros(3), np.zeros(4), POSE), "shape"),
            ((np.array([0.0, np.nan, 0.0, 0.0]), np.zeros(4), POSE), "finite"),
            ((q, np.zeros(4), np.array([0, 0, 1j, 0])), "real"),
        ):
            with pytest.raises(ValueError, match=match):
                be.reset(*bad)
    finally:
        be.close()


# ---- the plant's effects ---------------------------------------------------------------------


EFFECTS = {
    # name: (plant changes, what must move and which way)
    "friction": ({"coulomb": (0.2,) * 4, "viscous": (0.05,) * 4}, "slower"),
    "ripple": ({"ripple_amplitude": (0.3,) * 4, "ripple_periods": 24}, "differs"),
    "force": ({"external_force": ExternalForce((5.0, 0.0, 0.0))}, "+x"),
    "payload": ({"description": DESC.with_changes(payload_mass=0.2)}, "sags"),
}


@pytest.mark.parametrize("effect", sorted(EFFECTS))
@pytest.mark.parametrize("name", SIMULATED)
def test_each_plant_effect_is_measured(name: str, effect: str, request) -> None:
    """Open loop from the same start under the same torques (the nominal gravity hold plus a
    0.4 N*m, 3 Hz swing), with and without one effect: the effect shows, the physical way."""
    changes, expect = EFFECTS[effect]
    nominal = PlantConfig(DESC)
    disturbed = dataclasses.replace(nominal, **changes)
    q0 = kinematics.inverse(DESC, POSE)
    steps = 200
    t = np.arange(steps) * DT
    hold = _gravity_hold(nominal, q0, POSE)
    torques = hold + 0.4 * np.sin(2 * np.pi * 3 * t)[:, None] * np.array([1, -1, 1, -1])
    be = _make(name, nominal, request)
    try:
        base = _rollout(be, q0, torques)
        payload = effect == "payload"
        q_start = kinematics.inverse(disturbed.description, POSE) if payload else q0
        other = _rollout(be, q_start, torques, plant=disturbed)
        pose_other = be.platform_pose()
        again = _rollout(be, q0, torques, plant=nominal)  # back to the nominal plant
        pose_base = be.platform_pose()
    finally:
        be.close()
    np.testing.assert_array_equal(again, base)  # the effect went away with its plant
    dq_base, dq_other = base[:, 4:], other[:, 4:]
    if expect == "slower":
        assert np.mean(np.abs(dq_other)) < 0.9 * np.mean(np.abs(dq_base))
    elif expect == "differs":
        assert np.max(np.abs(other - base)) > 1e-3
    elif expect == "+x":
        assert pose_other[0] - pose_base[0] > 1e-3
    elif expect == "sags":  # heavier platform, same torques: it falls (z lower than nominal)
        assert pose_other[2] - pose_base[2] < -1e-3


# ---- stepping and closing --------------------------------------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_bad_torques_are_refused_before_stepping(name: str, request) -> None:
    be = _make(name, PlantConfig(DESC), request)
    try:
        q0 = kinematics.inverse(DESC, POSE)
        be.reset(q0, np.zeros(4), POSE)
        hold = _gravity_hold(be.plant, q0, POSE)
        be.step(hold)
        before = be.joint_state()
        bad = [
            (np.array([0.0, np.nan, 0.0, 0.0]), "finite"),
            (np.array([np.inf, 0.0, 0.0, 0.0]), "finite"),
            (np.zeros(3), "shape"),
            (np.zeros((1, 4)), "shape"),
            (np.zeros(4, dtype=complex), "real"),
            (np.array(["1", "2", "3", "4"]), "real"),
            (np.array([1e200, 0.0, 0.0, 0.0]), "range"),
        ]
        for tau, match in bad:
            with pytest.raises(ValueError, match=match):
                be.step(tau)
            if be.simulated:  # nothing was stepped
                after = be.joint_state()
                np.testing.assert_array_equal(after[0], before[0])
                np.testing.assert_array_equal(after[1], before[1])
    finally:
        be.close()


@pytest.mark.parametrize("name", NAMES)
def test_close_twice_is_a_no_op(name: str, request) -> None:
    be = _make(name, PlantConfig(DESC), request)
    be.close()
    be.close()


@pytest.mark.parametrize("name", NAMES)
def test_the_plant_is_read_only(name: str, request) -> None:
    be = _make(name, PlantConfig(DESC), request)
    try:
        with pytest.raises(AttributeError):
            be.plant = PlantConfig(DESC)  # type: ignore[misc]
    finally:
        be.close()


@pytest.mark.parametrize("name", SIMULATED)
def test_unknown_options_are_refused(name: str) -> None:
    with pytest.raises(TypeError):
        make_backend(name, PlantConfig(DESC), DT, no_such_option=1)


@pytest.mark.parametrize("name", NAMES)
def test_copying_a_backend_is_refused_clearly(name: str, request) -> None:
    import copy
    import pickle

    be = _make(name, PlantConfig(DESC), request)
    try:
        with pytest.raises(TypeError, match="cannot be deep-copied"):
            copy.deepcopy(be)
        with pytest.raises(TypeError, match="cannot be pickled"):
            pickle.dumps(be)
    finally:
        be.close()


def test_the_suite_covers_every_registered_backend() -> None:
    """Each registered backend is either simulated or hardware, so every check reaches it."""
    assert set(SIMULATED) | set(HARDWARE) == set(NAMES)
    assert {"pybullet", "analytic", "serial"} <= set(NAMES)
    assert os.environ.get("DELTA4_SKIP_CONFORMANCE") is None


def test_a_plant_change_at_reset_reaches_the_paper_rig_draws() -> None:
    """The env hands each episode's plant (with the seed's ripple phases) to the backend."""
    env = Delta4TrackEnv(backend="analytic", duration=0.01)
    try:
        env.reset(seed=0)
        phases0 = env.backend.plant.ripple_phase
        env.reset(seed=1)
        phases1 = env.backend.plant.ripple_phase
        assert phases0 != phases1
        assert env.backend.plant is not env.plant  # the episode's plant, not the template
        assert presets.PAPER_RIG.ripple_phase is None
    finally:
        env.close()
