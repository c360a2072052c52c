"""A joint-space PD(+I) law in SI units, written once: tau = kp e + kd e_dot (+ ki int e dt).

e = q_ref - q (section 3.3's sign), in rad; tau in N*m. It is not one of the paper's laws: it is
the utility loop delta4 uses wherever it needs a plain joint servo (``delta4 perf``'s controller
in the loop, the serial backend's approach to an episode's start pose, the HIL timing script),
and a baseline a user can register against (``baselines.make("pd", kp=..., kd=...)``).

:func:`pd_torque` is the compiled per-step kernel (one robot (4,) or a batch (n, 4));
:class:`JointPD` is the SB3-style predictor on the env's observation.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from numba import njit

from delta4_env import observation
from delta4_env._numba_cache import guard
from delta4_env.description import RobotDescription, load

guard(__file__, observation.__file__)  # pd_action compiles the observation layout in
_SIZE, _Q, _DQ = observation.SIZE, observation.Q0, observation.DQ0
_QR, _DQR = observation.Q_REF0, observation.DQ_REF0


@njit(cache=True)
def pd_torque(
    q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray, kp: float, kd: float
) -> np.ndarray:
    """kp (q_ref - q) + kd (dq_ref - dq), N*m, for arrays of any matching shape."""
    return kp * (q_ref - q) + kd * (dq_ref - dq)


@njit(cache=True)
def pd_action(obs: np.ndarray, kp: float, kd: float, peak: float) -> np.ndarray:
    """clip((kp e + kd e_dot) / peak, -1, 1) of observations (SIZE,) or (n, SIZE): one call."""
    flat = obs.reshape(-1, _SIZE)
    out = np.empty((flat.shape[0], 4), dtype=np.float32)
    for r in range(flat.shape[0]):
        for j in range(4):
            e = flat[r, _QR + j] - flat[r, _Q + j]
            de = flat[r, _DQR + j] - flat[r, _DQ + j]
            out[r, j] = min(1.0, max(-1.0, (kp * e + kd * de) / peak))
    return out


def _gain(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"joint PD gain {name} must be a finite number, got {value!r}")
    if value < 0:
        raise ValueError(f"joint PD gain {name} must be >= 0, got {value!r}")
    return float(value)


class JointPD:
    """tau = kp e + kd e_dot + ki I, I <- clip(I + e dt, +-integral_limit), as a normalized
    action tau / the env's authority (``action_torque``, default the command full scale) clipped
    to [-1, 1]. Gains in N*m/rad, N*m*s/rad, N*m/(rad*s).

    Defaults: the paper's PID proportional and derivative gains (Table 1: 40 V/deg, 0.2 V s/deg)
    through the units reading of the description (command full scale), no integral.
    """

    name: ClassVar[str] = "pd"
    display_name: ClassVar[str] = "joint PD"

    def __init__(
        self,
        *,
        dt: float = 1e-3,
        description: RobotDescription | None = None,
        kp: float | None = None,
        kd: float | None = None,
        ki: float = 0.0,
        integral_limit: float = 0.01,
        action_torque: float | None = None,
    ) -> None:
        self.description = load() if description is None else description
        d = self.description
        nm_per_volt_deg = d.command_full_scale_torque / d.command_full_scale_volts * 180 / math.pi
        self.kp = _gain("kp", 40.0 * nm_per_volt_deg if kp is None else kp)
        self.kd = _gain("kd", 0.2 * nm_per_volt_deg if kd is None else kd)
        self.ki = _gain("ki", ki)
        self.integral_limit = _gain("integral_limit", integral_limit)
        self.dt = float(dt)
        # N*m per unit action: the env's authority (default the drive's command full scale)
        self._peak = float(d.command_full_scale_torque if action_torque is None else action_torque)
        self.reset()

    def reset(self) -> None:
        self._integral = np.zeros(4)

    def torque(
        self, q: np.ndarray, dq: np.ndarray, q_ref: np.ndarray, dq_ref: np.ndarray
    ) -> np.ndarray:
        """The law's torque (N*m) for one robot, advancing the integral by ``dt``."""
        tau = pd_torque(q, dq, q_ref, dq_ref, self.kp, self.kd)
        if self.ki:
            lim = self.integral_limit
            self._integral = np.clip(self._integral + (q_ref - q) * self.dt, -lim, lim)
            tau = tau + self.ki * self._integral
        return tau

    def predict(
        self,
        observation_: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        """SB3 predictor: observation (SIZE,) or (n, SIZE) -> normalized action(s)."""
        obs = np.asarray(observation_, dtype=np.float64)[..., : observation.SIZE]  # no extras
        if episode_start is not None and np.any(episode_start):
            self.reset()
        if not self.ki:  # a plain PD: one compiled call, a single observation or a batch
            out = pd_action(np.ascontiguousarray(obs), self.kp, self.kd, self._peak)
            return (out[0] if obs.ndim == 1 else out), state
        q, dq = obs[..., observation.Q], obs[..., observation.DQ]
        q_ref, dq_ref = obs[..., observation.Q_REF], obs[..., observation.DQ_REF]
        tau = self.torque(q, dq, q_ref, dq_ref)
        return np.clip(tau / self._peak, -1.0, 1.0).astype(np.float32), state
