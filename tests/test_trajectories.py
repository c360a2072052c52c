"""Trajectories: exact derivatives of the built-ins, eq (36), resolve(), the joint reference."""

from __future__ import annotations

import math
import sys
import textwrap

import numpy as np
import pytest

from delta4_env import description, kinematics, trajectories
from delta4_env.errors import UnreachablePoseError
from delta4_env.trajectories import Trajectory

DESC = description.load()


@pytest.mark.parametrize("name", ["circle", "figure8", "helix", "pick_and_place"])
def test_builtin_derivatives_are_exact(name):
    traj = trajectories.resolve(name)
    assert isinstance(traj, Trajectory) and traj.name == name
    t = np.linspace(0.0, traj.period, 97)
    x, xd, xdd = traj.sample(t)
    assert x.shape == xd.shape == xdd.shape == (97, 4)
    h = 1e-4
    xp, xdp, _ = traj.sample(t + h)
    xm, xdm, _ = traj.sample(t - h)
    np.testing.assert_allclose(xd, (xp - xm) / (2 * h), rtol=0, atol=1e-8)
    np.testing.assert_allclose(xdd, (xdp - xdm) / (2 * h), rtol=0, atol=1e-7)
    h2 = 1e-3
    xp2, _, _ = traj.sample(t + h2)
    xm2, _, _ = traj.sample(t - h2)
    np.testing.assert_allclose(xdd, (xp2 - 2 * x + xm2) / h2**2, rtol=0, atol=1e-6)
    # periodic: the end of a period is its start
    np.testing.assert_allclose(x[-1], x[0], rtol=0, atol=1e-12)
    # and it moves
    assert np.abs(xd).max() > 0.01


def test_circle_is_eq_36():
    traj = trajectories.circle()
    assert traj.period == 10.0
    t = np.linspace(0.0, 10.0, 1001)
    x, xd, xdd = traj.sample(t)
    mm = 1e3 * x
    np.testing.assert_allclose(mm[:, 0], 100 * np.cos(0.2 * np.pi * t), rtol=0, atol=1e-11)
    np.testing.assert_allclose(mm[:, 1], 100 * np.sin(0.2 * np.pi * t), rtol=0, atol=1e-11)
    assert np.all(mm[:, 2] == -500.0)
    assert np.all(x[:, 3] == 0.0)
    w = 0.2 * np.pi
    np.testing.assert_allclose(1e3 * xd[:, 0], -100 * w * np.sin(w * t), rtol=0, atol=1e-11)
    np.testing.assert_allclose(1e3 * xdd[:, 1], -100 * w * w * np.sin(w * t), rtol=0, atol=1e-11)
    # radius 100 mm about the home pose
    np.testing.assert_allclose(np.hypot(mm[:, 0], mm[:, 1]), 100.0, rtol=1e-14)


def test_builtins_stay_inside_the_joint_limits():
    for name in trajectories.BUILTINS:
        traj = trajectories.resolve(name)
        ref = trajectories.joint_reference(DESC, traj, traj.period, 1e-3)
        assert ref.steps == round(traj.period / 1e-3)
        assert np.all(ref.q > DESC.joint_lower) and np.all(ref.q < DESC.joint_upper)


def test_joint_reference_matches_the_ik_and_its_derivatives():
    traj = trajectories.circle()
    ref = trajectories.joint_reference(DESC, traj, 0.5, 1e-3)
    assert ref.steps == 500 and ref.t[-1] == pytest.approx(0.5)
    np.testing.assert_allclose(ref.t, np.arange(501) * 1e-3)
    x, _, _ = traj.sample(ref.t)
    np.testing.assert_array_equal(ref.x, x)
    np.testing.assert_array_equal(ref.q, kinematics.inverse(DESC, x))
    h = 1e-4
    q_fd = (
        kinematics.inverse(DESC, traj.sample(ref.t + h)[0])
        - kinematics.inverse(DESC, traj.sample(ref.t - h)[0])
    ) / (2 * h)
    np.testing.assert_allclose(ref.dq, q_fd, rtol=0, atol=1e-7)


def test_joint_reference_refuses_a_bad_duration():
    for duration in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="duration"):
            trajectories.joint_reference(DESC, trajectories.circle(), duration, 1e-3)


# ---- user trajectories -----------------------------------------------------------------------

MODULE = "delta4_user_traj_{}"


@pytest.fixture
def user_module(tmp_path, monkeypatch, request):
    """A throwaway module on sys.path holding a callable, a Trajectory and a non-callable."""
    name = MODULE.format(abs(hash(request.node.name)) % 10**8)
    (tmp_path / f"{name}.py").write_text(
        textwrap.dedent(
            """
            import math

            from delta4_env import trajectories

            def wobble(t):
                return (0.05 * math.sin(2.0 * t), 0.02 * math.cos(t), -0.5, 0.1 * math.sin(t))

            wobble.period = 3.0

            def jump(t):
                # leaves the workspace at t = 0.1 s
                return (0.0 if t < 0.1 else 0.9, 0.0, -0.5, 0.0)

            def too_high(t):
                # reachable, but arm 1 must rise past the -30 deg joint limit from t = 0.2 s
                return (0.0 if t < 0.2 else 0.12, 0.0 if t < 0.2 else 0.12, -0.30, 0.0)

            SMALL_CIRCLE = trajectories.circle(radius=0.05, period=4.0)
            NOT_CALLABLE = 3
            """
        )
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, name, raising=False)
    yield name
    sys.modules.pop(name, None)


def test_resolve_module_attr_wraps_a_user_callable(user_module):
    traj = trajectories.resolve(f"{user_module}:wobble")
    assert isinstance(traj, Trajectory)
    assert traj.name == f"{user_module}:wobble"
    assert traj.period == 3.0  # taken from the callable's attribute
    t = np.linspace(0.0, 3.0, 31)
    x, xd, xdd = traj.sample(t)
    np.testing.assert_allclose(x[:, 0], 0.05 * np.sin(2 * t), rtol=0, atol=1e-15)
    np.testing.assert_allclose(x[:, 2], -0.5)
    # 4th-order central differences of the callable (step 1e-3 s)
    np.testing.assert_allclose(xd[:, 0], 0.1 * np.cos(2 * t), rtol=0, atol=1e-10)
    np.testing.assert_allclose(xd[:, 3], 0.1 * np.cos(t), rtol=0, atol=1e-10)
    np.testing.assert_allclose(xdd[:, 0], -0.2 * np.sin(2 * t), rtol=0, atol=1e-6)
    np.testing.assert_allclose(xdd[:, 1], -0.02 * np.cos(t), rtol=0, atol=1e-6)


def test_resolve_module_attr_returns_a_trajectory_object_as_is(user_module):
    traj = trajectories.resolve(f"{user_module}:SMALL_CIRCLE")
    module = sys.modules[user_module]
    assert traj is module.SMALL_CIRCLE
    assert traj.period == 4.0


def test_resolve_passes_trajectories_and_wraps_plain_callables():
    circle = trajectories.circle()
    assert trajectories.resolve(circle) is circle

    def hover(t):
        return (0.0, 0.0, -0.5, 0.0)

    traj = trajectories.resolve(hover)
    assert traj.name == "hover"
    x, xd, _ = traj.sample(np.array([0.0, 1.0]))
    np.testing.assert_allclose(x, [[0, 0, -0.5, 0]] * 2)
    np.testing.assert_allclose(xd, 0.0, atol=1e-12)


def test_user_callable_with_a_wrong_shape_is_refused():
    traj = trajectories.resolve(lambda t: (0.0, 0.0, -0.5))
    with pytest.raises(ValueError, match=r"\(x, y, z, theta\)"):
        traj.sample(np.array([0.0]))


def test_unknown_name_raises_naming_it():
    with pytest.raises(ValueError, match="'sqaure'") as info:
        trajectories.resolve("sqaure")
    assert "circle" in str(info.value)  # the valid names are listed


def test_missing_module_raises_naming_it():
    with pytest.raises(ValueError, match="delta4_no_such_module_xyz"):
        trajectories.resolve("delta4_no_such_module_xyz:path")


def test_missing_attribute_raises_naming_it(user_module):
    with pytest.raises(ValueError, match="'nope'") as info:
        trajectories.resolve(f"{user_module}:nope")
    assert user_module in str(info.value)


def test_non_callable_attribute_raises_naming_it(user_module):
    with pytest.raises(ValueError, match="NOT_CALLABLE"):
        trajectories.resolve(f"{user_module}:NOT_CALLABLE")


def test_non_string_spec_is_refused():
    with pytest.raises(ValueError, match="42"):
        trajectories.resolve(42)  # type: ignore[arg-type]


def test_joint_reference_names_the_time_of_an_unreachable_pose(user_module):
    traj = trajectories.resolve(f"{user_module}:jump")
    with pytest.raises(UnreachablePoseError) as info:
        trajectories.joint_reference(DESC, traj, 0.3, 1e-3)
    message = str(info.value)
    assert "t = 0.1 s" in message
    assert "0.9, 0, -0.5, 0" in message


def test_joint_reference_names_the_time_a_joint_limit_is_left(user_module):
    traj = trajectories.resolve(f"{user_module}:too_high")
    q_high = kinematics.inverse(DESC, np.array([0.12, 0.12, -0.30, 0.0]))
    assert np.degrees(q_high).min() < -30.0  # the premise: reachable but outside the limits
    with pytest.raises(UnreachablePoseError) as info:
        trajectories.joint_reference(DESC, traj, 0.3, 1e-3)
    message = str(info.value)
    assert "t = 0.2 s" in message
    assert "joint limits" in message
    assert trajectories.resolve(f"{user_module}:too_high").name in message
