"""Speed of the native vector envs: robot-steps/s of the batched analytic kernel with the SSMC
base law in the loop, and agent steps/s of the residual agent's batched VecEnv.

    python scripts/vector_speed.py [--envs 256] [--seconds 5] [--json]

Robot-steps/s: control periods (1 kHz) summed over the batch per wall second, the SSMC law
computing every robot in one call each period (a zero residual). Agent steps/s: decisions of
the residual agent (rate_divider 10) summed over the batch, random residuals.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

import baselines
from agents.vec_env import ResidualBatchVecEnv
from delta4_env.authority import DEFAULT_AUTHORITY, authority
from delta4_env.description import load
from delta4_env.presets import preset
from delta4_env.tasks import make_task
from delta4_env.vector import kernels


def _venv(n: int, rate_divider: int) -> ResidualBatchVecEnv:
    desc = load(None)
    auth = authority(DEFAULT_AUTHORITY, desc)
    task = make_task("track", desc, 1e-3)
    base = baselines.make_from_spec("ssmc", 1e-3, desc, None, action_torque=auth.torque)
    return ResidualBatchVecEnv(
        n, task, desc, preset("paper-rig"), auth, base, alpha=0.3, rate_divider=rate_divider,
        features=("e", "e_dot", "eps", "q_ref", "dq_ref", "ddq_ref"),
        reward=(40.0, 20.0, 0.99, 0.0),
    )  # fmt: skip


def measure(n: int, seconds: float, rate_divider: int, zero: bool) -> float:
    """Agent steps/s summed over ``n`` envs (robot-steps/s = this x rate_divider)."""
    venv = _venv(n, rate_divider)
    venv.seed(0)
    venv.reset()
    rng = np.random.default_rng(0)
    actions = np.zeros((n, 4), np.float32)
    venv.step(actions)  # compiled paths warm
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        if not zero:
            actions = rng.uniform(-1, 1, size=(n, 4)).astype(np.float32)
        venv.step(actions)
        steps += n
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    kernels.warm_up()
    robot = measure(args.envs, args.seconds, 1, zero=True)
    agent = measure(args.envs, args.seconds, 10, zero=False)
    result = {
        "envs": args.envs,
        "robot_steps_per_s_ssmc": round(robot),
        "agent_steps_per_s_rate10": round(agent),
        "robot_steps_per_s_rate10": round(agent * 10),
    }
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))


if __name__ == "__main__":
    main()
