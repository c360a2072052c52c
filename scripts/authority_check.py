"""What an action of ones applies on each backend (``info["torque"]``), against the robot
description's ``command_full_scale_torque``; and the peak command of a controller on the circle.

    python scripts/authority_check.py [--controller residual]
"""

from __future__ import annotations

import argparse

import numpy as np

import baselines
from delta4_env.env import Delta4TrackEnv
from delta4_env.evaluation import run_episode


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--controller", default="residual")
    args = p.parse_args()
    for backend in ("pybullet", "mujoco", "analytic"):
        env = Delta4TrackEnv(backend=backend)
        env.reset(seed=0)
        info = env.step(np.ones(4))[4]
        full = env.description.command_full_scale_torque
        print(f"{backend}: step(ones) applies {info['torque'].tolist()} N*m; "
              f"command_full_scale_torque {full} N*m")  # fmt: skip
        env.close()
    env = Delta4TrackEnv(backend="analytic")
    r = run_episode(env, baselines.for_env(args.controller, env), seed=0)
    print(f"{args.controller} on the circle (analytic): peak command {r.peak_torque_nm} N*m, "
          f"{100 * r.saturated_fraction:.1f} % of the steps at the full scale on some joint, "
          f"authority {r.authority}")  # fmt: skip
    env.close()


if __name__ == "__main__":
    main()
