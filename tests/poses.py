"""Random reachable poses for tests (shared: kinematics, dynamics, cross-validation)."""

from __future__ import annotations

import numpy as np

from delta4_env import kinematics
from delta4_env.description import RobotDescription


def reachable_poses(
    desc: RobotDescription,
    n: int,
    seed: int,
    low: tuple[float, float, float, float] = (-0.15, -0.15, -0.65, -0.6),
    high: tuple[float, float, float, float] = (0.15, 0.15, -0.40, 0.6),
    include_home: bool = False,
) -> np.ndarray:
    """``n`` poses (n, 4) drawn uniformly in [low, high] that the IK reaches within the joint
    limits; the home pose first if ``include_home``."""
    rng = np.random.default_rng(seed)
    out = [np.asarray(desc.home_pose, dtype=float)] if include_home else []
    while len(out) < n:
        x = rng.uniform(low, high)
        try:
            q = kinematics.inverse(desc, x)
        except ValueError:
            continue
        if np.all(q > desc.joint_lower) and np.all(q < desc.joint_upper):
            out.append(x)
    return np.array(out)
