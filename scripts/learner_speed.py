"""Gradient steps/s of SAC's update on this machine: stable-baselines3 (torch) against SBX (JAX).

    python scripts/learner_speed.py [--steps 2000] [--batch 256] [--net 64]

Both learners train on the residual agent's batched env (16 envs, the analytic model) with the
same network, batch size and UTD; the figure is gradient steps per wall second of ``learn()``
after the replay buffer holds ``learning_starts`` transitions (collection included, the same
for both).
"""

from __future__ import annotations

import argparse
import time

import baselines
from agents.vec_env import ResidualBatchVecEnv
from delta4_env.authority import DEFAULT_AUTHORITY, authority
from delta4_env.description import load
from delta4_env.presets import preset
from delta4_env.tasks import make_task


def venv(n: int) -> ResidualBatchVecEnv:
    desc = load(None)
    auth = authority(DEFAULT_AUTHORITY, desc)
    base = baselines.make_from_spec("ssmc", 1e-3, desc, None, action_torque=auth.torque)
    return ResidualBatchVecEnv(
        n, make_task("track", desc, 1e-3), desc, preset("paper-rig"), auth, base, alpha=0.9,
        rate_divider=10, features=("q_ref", "dq_ref", "ddq_ref"), reward=(40.0, 20.0, 0.95, 0.0),
    )  # fmt: skip


def measure(cls, n_envs: int, steps: int, batch: int, net: int, grad: int) -> float:
    model = cls(
        "MlpPolicy", venv(n_envs), learning_starts=1000, batch_size=batch, gradient_steps=grad,
        policy_kwargs={"net_arch": [net, net]}, seed=0, verbose=0,
    )  # fmt: skip
    model.learn(total_timesteps=1000 + n_envs * 50)  # buffer filled, compiled
    start = time.perf_counter()
    model.learn(total_timesteps=steps, reset_num_timesteps=False)
    wall = time.perf_counter() - start
    return (steps / n_envs) * grad / wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--net", type=int, default=64)
    parser.add_argument("--envs", type=int, default=16)
    parser.add_argument("--grad", type=int, default=8)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(1)
    from stable_baselines3 import SAC

    rows = [("sb3 (torch)", SAC)]
    try:
        import sbx

        rows.append(("sbx (jax)", sbx.SAC))
    except ImportError:
        print("sbx not installed (pip install -e '.[sbx]')")
    for name, cls in rows:
        rate = measure(cls, args.envs, args.steps, args.batch, args.net, args.grad)
        print(f"{name}: {rate:.0f} gradient steps/s (batch {args.batch}, net {args.net}x2)")


if __name__ == "__main__":
    main()
