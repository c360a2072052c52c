"""The native vector envs on the analytic model's batched kernel: env i of a batch equals the
single env with the same seed, bit for bit (Gymnasium's vector env and the residual agent's SB3
VecEnv), and both follow their library's conventions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import baselines
from agents import features as feat
from agents.residual_wrapper import ResidualWrapper
from agents.training.envs import TrainingReward
from agents.vec_env import ResidualBatchVecEnv
from delta4_env.authority import DEFAULT_AUTHORITY, authority
from delta4_env.description import load
from delta4_env.env import Delta4Env, Delta4TrackEnv
from delta4_env.errors import ArgumentError
from delta4_env.presets import preset
from delta4_env.tasks import make_task
from delta4_env.vector.env import Delta4VectorEnv

N = 3
SEED = 11


def _single(seed: int, **kw):
    env = Delta4TrackEnv(backend="analytic", duration=0.05, **kw)
    env.reset(seed=seed)
    return env


def test_gym_vector_env_row_equals_single_env():
    venv = gym.make_vec(
        "delta4_env:Delta4Track-v1",
        num_envs=N,
        vectorization_mode="vector_entry_point",
        backend="analytic",
        duration=0.05,
    )
    assert isinstance(venv.unwrapped, Delta4VectorEnv)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    obs, _ = venv.reset(seed=SEED)
    singles = [Delta4TrackEnv(backend="analytic", duration=0.05) for _ in range(N)]
    first = [s.reset(seed=SEED + i)[0] for i, s in enumerate(singles)]
    np.testing.assert_array_equal(obs, np.stack(first))
    rng = np.random.default_rng(0)
    ended_once = False
    for _ in range(60):
        a = rng.uniform(-0.3, 0.3, size=(N, 4)).astype(np.float32)
        obs, rew, term, trunc, info = venv.step(a)
        for i, s in enumerate(singles):
            if getattr(s, "_done_for_test", False):
                continue
            o, r, te, tr, inf = s.step(a[i])
            np.testing.assert_array_equal(obs[i], o)
            assert rew[i] == r
            assert (term[i], trunc[i]) == (te, tr)
            np.testing.assert_array_equal(info["tracking_error"][i], inf["tracking_error"])
            if te or tr:
                s._done_for_test = True
                ended_once = True
    assert ended_once  # the 50-step episodes ended inside the loop: the truncation matches
    venv.close()


def test_gym_vector_env_refusals():
    with pytest.raises(ArgumentError, match="backend"):
        Delta4VectorEnv(2, backend="pybullet")
    venv = Delta4VectorEnv(2, backend="analytic", duration=0.05)
    with pytest.raises(RuntimeError, match="reset"):
        venv.step(np.zeros((2, 4)))
    venv.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 4)))
    with pytest.raises(ValueError, match="finite"):
        venv.step(np.full((2, 4), np.nan))


def _batch_env(n: int, features, reward=(40.0, 20.0, 0.99, 0.0), duration=0.05):
    desc = load(None)
    auth = authority(DEFAULT_AUTHORITY, desc)
    task = make_task("track", desc, 1e-3, duration=duration)
    base = baselines.make_from_spec("ssmc", 1e-3, desc, None, action_torque=auth.torque)
    return ResidualBatchVecEnv(
        n,
        task,
        desc,
        preset("paper-rig"),
        auth,
        base,
        alpha=0.3,
        rate_divider=10,
        features=features,
        reward=reward,
    )


def test_residual_batch_row_equals_single_training_stack():
    groups = ("e", "e_dot", "eps", "q_ref", "dq_ref", "ddq_ref")
    reward = (40.0, 20.0, 0.99, 0.5)
    venv = _batch_env(N, groups, reward)
    venv.seed(SEED)
    obs = venv.reset()
    stacks = []
    for i in range(N):
        env = ResidualWrapper(
            Delta4TrackEnv(backend="analytic", duration=0.05, disturbance="paper-rig"),
            base="ssmc",
            alpha=0.3,
            rate_divider=10,
            features=groups,
        )
        env = TrainingReward(env, 40.0, 20.0, 0.99, 10, 0.5)
        o, _ = env.reset(seed=SEED + i)
        np.testing.assert_array_equal(obs[i], o)
        stacks.append(env)
    rng = np.random.default_rng(1)
    for step in range(8):  # 5 agent steps per episode: one autoreset inside
        a = rng.uniform(-1.2, 1.2, size=(N, 4)).astype(np.float32)
        obs, rew, done, infos = venv.step(a)
        for i, env in enumerate(stacks):
            o, r, te, tr, _ = env.step(a[i])
            assert rew[i] == np.float32(r), (step, i)
            assert done[i] == (te or tr)
            if te or tr:
                np.testing.assert_array_equal(infos[i]["terminal_observation"], o)
                assert infos[i]["TimeLimit.truncated"] == (tr and not te)
                # SB3 resets with no seed: the env's generator continues
                o, _ = env.reset()
            np.testing.assert_array_equal(obs[i], o)


def test_residual_batch_is_an_sb3_vec_env():
    from stable_baselines3 import SAC

    venv = _batch_env(4, feat.GROUPS)
    model = SAC("MlpPolicy", venv, learning_starts=10, batch_size=16, seed=0, device="cpu")
    model.learn(total_timesteps=40)
    assert model.num_timesteps == 40
    with pytest.raises(ValueError, match="shape"):
        venv.step(np.zeros((3, 4)))


def test_residual_batch_checkpoint_resumes_exactly():
    venv = _batch_env(2, ("e", "q_ref"))
    venv.seed(3)
    venv.reset()
    a = np.full((2, 4), 0.2, dtype=np.float32)
    venv.step(a)
    (state, _) = venv.env_method("checkpoint_state")
    after = venv.step(a)
    venv.env_method("restore", state, indices=[0])
    again = venv.step(a)
    np.testing.assert_array_equal(after[0], again[0])
    np.testing.assert_array_equal(after[1], again[1])


def test_reach_vector_env_row_equals_single_env():
    venv = gym.make_vec(
        "delta4_env:Delta4Reach-Analytic-v1", num_envs=N, vectorization_mode="vector_entry_point"
    )
    obs, _ = venv.reset(seed=5)
    singles = [Delta4Env("reach", backend="analytic") for _ in range(N)]
    np.testing.assert_array_equal(
        obs, np.stack([s.reset(seed=5 + i)[0] for i, s in enumerate(singles)])
    )
    done = [False] * N
    for k in range(300):  # the random moves end episodes at a joint limit within 300 steps
        a = np.random.default_rng(k).uniform(-0.5, 0.5, (N, 4)).astype(np.float32)
        obs, rew, term, trunc, _ = venv.step(a)
        for i, s in enumerate(singles):
            if done[i]:
                continue
            o, r, te, tr, _ = s.step(a[i])
            np.testing.assert_array_equal(obs[i], o)
            assert (rew[i], term[i], trunc[i]) == (r, te, tr)
            done[i] = te or tr
    assert any(done)
