"""Env copies are real or refused: ``copy.deepcopy`` and ``pickle`` of a delta4 env give an
independent environment (its own engine) in the same state, bit for bit; what cannot be copied
(a real robot, a closed env, a local function as trajectory for pickle) is a clear TypeError.
A complex or object-dtype action is refused like NaN: ValueError, nothing stepped."""

from __future__ import annotations

import copy
import gc
import pickle

import gymnasium as gym
import numpy as np
import pytest

from delta4_env.env import Delta4TrackEnv

BACKENDS = ["pybullet", "analytic"]


def _advance(env, n: int, seed: int = 3) -> np.random.Generator:
    env.reset(seed=seed)
    rng = np.random.default_rng(0)
    for _ in range(n):
        env.step(rng.uniform(-0.3, 0.3, 4))
    return rng


def _same_future(a, b, rng: np.random.Generator, n: int = 30) -> None:
    for _ in range(n):
        action = rng.uniform(-0.3, 0.3, 4)
        oa, ra, ta, tra, ia = a.step(action)
        ob, rb, tb, trb, ib = b.step(action)
        np.testing.assert_array_equal(oa, ob)
        assert (ra, ta, tra) == (rb, tb, trb)
        np.testing.assert_array_equal(ia["torque"], ib["torque"])


@pytest.mark.parametrize("backend", BACKENDS)
def test_deepcopy_is_an_independent_env_in_the_same_state(backend):
    env = Delta4TrackEnv(backend=backend, duration=0.3, disturbance="noise")  # noise: RNG draws
    rng = _advance(env, 40)
    twin = copy.deepcopy(env)
    assert twin.backend is not env.backend
    np.testing.assert_array_equal(twin.backend.joint_state()[0], env.backend.joint_state()[0])
    # stepping the copy does not move the original
    q_before = env.backend.joint_state()[0]
    twin.step(np.full(4, 0.5))
    np.testing.assert_array_equal(env.backend.joint_state()[0], q_before)
    twin.close()
    del twin
    gc.collect()  # closing / collecting the copy must not disconnect the original
    twin = copy.deepcopy(env)
    _same_future(env, twin, rng)
    twin.close()
    env.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_pickle_round_trip_is_the_same_state(backend):
    env = Delta4TrackEnv(backend=backend, duration=0.3, trajectory="figure8")
    rng = _advance(env, 25)
    clone = pickle.loads(pickle.dumps(env))
    assert clone.backend is not env.backend and clone._k == env._k == 25
    _same_future(env, clone, rng)
    clone.close()
    env.close()


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_state_copy_deep_into_an_episode_steps_on_bit_for_bit(backend):
    """PyBullet and the analytic model copy their engine's state (no replay), with the default
    disturbances (friction, ripple, sensors), hundreds of steps in and hundreds on."""
    import baselines

    env = Delta4TrackEnv(backend=backend, duration=1.0)
    assert env.backend.copies_state
    law = baselines.make("ssmc", dt=env.dt, description=env.description)
    obs, _ = env.reset(seed=3)
    for _ in range(400):
        obs = env.step(law.predict(obs)[0])[0]
    twin = copy.deepcopy(env)
    assert twin._actions == [] and env._actions == []  # nothing recorded, nothing replayed
    for _ in range(400):
        action = law.predict(obs)[0]
        obs, r, term, trunc, _ = env.step(action)
        twin_obs, twin_r, *_ = twin.step(action)
        np.testing.assert_array_equal(twin_obs, obs)
        assert twin_r == r and not (term or trunc)
    twin.close()
    env.close()


def test_a_backend_without_state_copies_is_copied_by_replay(monkeypatch):
    from delta4_env.backends.pybullet.backend import PyBulletBackend

    monkeypatch.setattr(PyBulletBackend, "copies_state", False)
    env = Delta4TrackEnv(backend="pybullet", duration=0.3)
    rng = _advance(env, 60)
    assert len(env._actions) == 60
    twin = copy.deepcopy(env)
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(30):
        action = rng.uniform(-0.3, 0.3, 4)
        obs = env.step(action)[0]
        np.testing.assert_array_equal(twin.step(action)[0], obs)
        np.testing.assert_array_equal(clone.step(action)[0], obs)
    twin.close()
    clone.close()
    env.close()


def test_copies_before_reset_and_of_gym_make_wrappers():
    fresh = Delta4TrackEnv(backend="analytic", duration=0.1)
    twin = copy.deepcopy(fresh)
    np.testing.assert_array_equal(twin.reset(seed=1)[0], fresh.reset(seed=1)[0])
    wrapped = gym.make("delta4_env:Delta4Track-v1", backend="analytic", duration=0.1)
    wrapped.reset(seed=2)
    wrapped.step(np.zeros(4, dtype=np.float32))
    for other in (copy.deepcopy(wrapped), pickle.loads(pickle.dumps(wrapped))):
        assert other.unwrapped is not wrapped.unwrapped and other.unwrapped._k == 1
        assert other.unwrapped.spec.id == "Delta4Track-v1"
        a, b = wrapped.unwrapped.backend.joint_state()[0], other.unwrapped.backend.joint_state()[0]
        np.testing.assert_array_equal(a, b)
        other.close()
    for env in (twin, fresh, wrapped):
        env.close()


def test_the_reach_task_copies_too():
    env = gym.make("delta4_env:Delta4Reach-v1", backend="analytic")
    env.reset(seed=4)
    for _ in range(20):
        env.step(np.zeros(4, dtype=np.float32))
    twin, clone = copy.deepcopy(env), pickle.loads(pickle.dumps(env))
    action = np.full(4, 0.1, dtype=np.float32)
    ref = env.step(action)
    for other in (twin, clone):
        out = other.step(action)
        np.testing.assert_array_equal(out[0], ref[0])
        assert out[1] == ref[1]
        other.close()
    env.close()


def test_the_callers_pickler_decides_what_can_be_pickled():
    """A local function as the trajectory: the standard pickle refuses it with its own error,
    cloudpickle (the caller's pickler, e.g. a SubprocVecEnv's) pickles the env; a deep copy
    shares it (immutable)."""
    import cloudpickle

    env = Delta4TrackEnv(
        backend="analytic", duration=0.1, trajectory=lambda t: (0.0, 0.0, -0.5, 0.0)
    )
    env.reset(seed=3)
    env.step(np.zeros(4))
    with pytest.raises((pickle.PicklingError, AttributeError, TypeError), match="local"):
        pickle.dumps(env)
    clone = cloudpickle.loads(cloudpickle.dumps(env))
    assert clone._k == 1
    np.testing.assert_array_equal(clone.backend.joint_state()[0], env.backend.joint_state()[0])
    clone.close()
    copy.deepcopy(env).close()
    env.close()


def test_what_cannot_be_copied_is_a_clear_type_error():
    env = Delta4TrackEnv(backend="analytic", duration=0.1)
    env.close()
    with pytest.raises(TypeError, match="closed delta4 environment cannot be deep-copied"):
        copy.deepcopy(env)
    with pytest.raises(TypeError, match="closed delta4 environment cannot be pickled"):
        pickle.dumps(env)


def test_a_real_robot_is_never_copied(monkeypatch):
    env = Delta4TrackEnv(backend="analytic", duration=0.1)
    monkeypatch.setattr(type(env.backend), "simulated", False)
    with pytest.raises(TypeError, match=r"real robot .* cannot be deep-copied"):
        copy.deepcopy(env)
    with pytest.raises(TypeError, match=r"real robot .* cannot be pickled"):
        pickle.dumps(env)
    env.close()


def test_a_backend_that_does_not_repeat_is_refused(monkeypatch):
    env = Delta4TrackEnv(backend="analytic", duration=0.1)
    _advance(env, 5)
    original = type(env.backend).joint_state
    calls = {"n": 0}

    def drifting(self):
        q, dq = original(self)
        calls["n"] += 1
        return (q + 1e-9, dq) if self is not env.backend else (q, dq)

    monkeypatch.setattr(type(env.backend), "joint_state", drifting)
    with pytest.raises(TypeError, match="did not repeat the episode"):
        copy.deepcopy(env)
    env.close()


@pytest.mark.parametrize(
    "action",
    [
        np.array([1j, 0, 0, 0]),
        np.array([0.1, 0.0, 0.0, 0.0], dtype=np.complex64),
        np.array([None, 0, 0, 0], dtype=object),
        np.array([0.1, 0.0, 0.0, 0.0], dtype=object),
        np.array(["0.1", "0", "0", "0"]),
        [0.1, 0.0, 0.0, 1j],
    ],
    ids=["complex", "complex64", "object-none", "object-floats", "strings", "list-complex"],
)
def test_complex_or_object_action_is_refused_and_nothing_is_stepped(action):
    env = Delta4TrackEnv(backend="analytic", duration=0.1)
    env.reset(seed=0)
    q = env.backend.joint_state()[0]
    with pytest.raises(ValueError, match="action must be real numbers"):
        env.step(action)
    np.testing.assert_array_equal(env.backend.joint_state()[0], q)
    assert env._k == 0 and env._actions == []
    env.close()
