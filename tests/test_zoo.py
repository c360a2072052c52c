"""The shipped RL Zoo file (delta4_env/data/zoo/sac.yml) and the third-party clients: SB3's SAC
built from the file's keyword arguments, the Zoo itself when rl_zoo3 is installed, and
TorchRL's check_env_specs on the MuJoCo ids when torchrl and mujoco are."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium as gym
import pytest

import delta4_env
from delta4_env import zoo

ZOO_IDS = ("Delta4Track-Analytic-100Hz-v1", "Delta4Reach-Analytic-100Hz-v1")


def test_the_zoo_file_is_shipped_and_names_registered_ids_only():
    import yaml

    table = yaml.safe_load(zoo.path("sac").read_text())
    assert set(ZOO_IDS) <= set(table)
    assert set(table) <= set(delta4_env.ENV_IDS)
    for entry in table.values():  # no wrapper or normalization: the env needs none
        assert not {"normalize", "env_wrapper", "frame_stack"} & set(entry)


def test_an_unknown_algorithm_or_id_names_what_there_is():
    with pytest.raises(FileNotFoundError, match="sac"):
        zoo.path("nope")
    with pytest.raises(KeyError, match="Delta4Track-Analytic-100Hz-v1"):
        zoo.hyperparameters("CartPole-v1")


@pytest.mark.parametrize("env_id", ZOO_IDS)
def test_sb3_sac_builds_and_learns_with_the_files_kwargs(env_id: str):
    from stable_baselines3 import SAC

    kwargs = zoo.sb3_kwargs(env_id)
    policy = kwargs.pop("policy")
    env = gym.make(env_id)
    try:
        kwargs["learning_starts"] = 32  # a few updates, not the file's warm-up
        model = SAC(policy, env, device="cpu", seed=0, **kwargs)
        assert model.gamma == kwargs["gamma"] and model.batch_size == kwargs["batch_size"]
        assert model.policy.net_arch == kwargs["policy_kwargs"]["net_arch"]
        assert zoo.hyperparameters(env_id)["n_timesteps"] >= 1e4
        model.learn(64)
        assert model.num_timesteps == 64
    finally:
        env.close()


def test_the_rl_zoo_trains_on_the_bare_id_with_the_shipped_file(tmp_path):
    pytest.importorskip("rl_zoo3")
    cmd = [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "sac",
        "--env", "Delta4Track-Analytic-100Hz-v1", "--gym-packages", "delta4_env",
        "--conf-file", str(zoo.path("sac")), "-n", "200", "--eval-freq", "-1",
        "--num-threads", "1", "--device", "cpu", "-f", str(tmp_path),
        "-params", "learning_starts:100",
    ]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert result.returncode == 0, result.stderr[-2000:]
    assert list(tmp_path.glob("sac/Delta4Track-Analytic-100Hz-v1_1/*.zip"))


@pytest.mark.parametrize("env_id", ["Delta4Track-MuJoCo-v1", "Delta4Reach-MuJoCo-100Hz-v1"])
def test_torchrl_check_env_specs_on_the_mujoco_ids(env_id: str):
    pytest.importorskip("mujoco")
    pytest.importorskip("torchrl")
    from torchrl.envs import GymEnv
    from torchrl.envs.utils import check_env_specs

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = GymEnv(env_id)  # no kwargs: TorchRL owns the word ``backend``
        check_env_specs(env)
        env.close()
    assert [str(w.message) for w in caught] == []
