"""``Delta4Track-v0``: joint-space trajectory tracking for the 4-DOF parallel robot.

Action: normalized joint torque commands in [-1, 1]^4 (times the drive's peak torque, N*m).
Observation: float32 ``[q, dq, q_ref, dq_ref, ddq_ref, e, eps]`` (see
:mod:`delta4_env.observation`), measured through the sensor model; e = q_ref - q and
eps = H e (eq 7). Reward: -(w_track |e|^2 + w_sync |eps|^2 + w_effort |a|^2) with the errors
in degrees (the unit of the paper's tables); each term is in ``info``.

The reference is computed once, at construction (IK eq 3 and its exact derivatives); a step
only indexes it. ``terminated`` when the simulation breaks (loop-closure error above
``max_closure_error`` or a non-finite state) or a joint leaves its limits, with
``info["termination_reason"]``; ``truncated`` at the trajectory's end.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import gymnasium as gym
import numpy as np

from delta4_env import description as description_mod
from delta4_env import disturbances as dist_mod
from delta4_env import kinematics
from delta4_env._kernels import (
    FLAG_CLIPPED,
    STATUS_NONFINITE,
    TERM_CLOSURE,
    TERM_NONE,
    TERM_NONFINITE,
    command,
    sense,
    warm_up,
)
from delta4_env.backends import DEFAULT_BACKEND, Backend, make_backend
from delta4_env.backends.base import display_available
from delta4_env.description import RobotDescription
from delta4_env.errors import PhysicsError
from delta4_env.safety import SafetyLimits
from delta4_env.trajectories import JointReference, Trajectory, joint_reference, resolve

DEG2 = (180.0 / math.pi) ** 2


@dataclasses.dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward terms: squared tracking error and synchronization error (deg^2)
    and squared normalized action."""

    tracking: float = 1.0
    sync: float = 1.0
    effort: float = 0.0

    def __post_init__(self) -> None:
        for name in ("tracking", "sync", "effort"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"reward weight {name!r} must be a finite number >= 0")


class Delta4TrackEnv(gym.Env):
    """Track a Cartesian trajectory with the robot's four joint torques."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 30}

    def __init__(
        self,
        trajectory: str | Trajectory = "circle",
        duration: float | None = None,
        control_hz: float = 1000.0,
        substeps: int = 1,
        backend: str = DEFAULT_BACKEND,
        disturbance: str | dist_mod.Disturbances = dist_mod.DEFAULT_PRESET,
        fault: str | dist_mod.ActuatorFault | None = None,
        reward_weights: RewardWeights | dict[str, float] | None = None,
        description: RobotDescription | str | None = None,
        max_closure_error: float = 2e-3,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (480, 360),
        backend_options: dict[str, Any] | None = None,
    ) -> None:
        super().__init__()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}: use one of {self.metadata['render_modes']}"
            )
        if not (
            isinstance(control_hz, int | float) and math.isfinite(control_hz) and control_hz > 0
        ):
            raise ValueError(f"control_hz must be a positive number, got {control_hz!r}")
        self.render_mode = render_mode
        self.render_size = render_size
        self.dt = 1.0 / float(control_hz)
        if isinstance(description, RobotDescription):
            self.description = description
        else:
            self.description = description_mod.load(description)
        self.trajectory = resolve(trajectory)
        self.duration = float(self.trajectory.period if duration is None else duration)
        self.reference: JointReference = joint_reference(
            self.description, self.trajectory, self.duration, self.dt
        )
        if isinstance(reward_weights, dict):
            reward_weights = RewardWeights(**reward_weights)
        self.reward_weights = reward_weights or RewardWeights()
        self.disturbances = dist_mod.preset(disturbance).with_fault(
            fault if fault is not None else dist_mod.preset(disturbance).fault
        )
        self.plant = dist_mod.make_plant(self.description, self.disturbances)
        self._sensors = dist_mod.SensorModel(self.description, self.disturbances)
        self.safety = SafetyLimits.from_description(self.description)
        if not (math.isfinite(max_closure_error) and max_closure_error > 0):
            raise ValueError(f"max_closure_error must be > 0 m, got {max_closure_error!r}")
        self.max_closure_error = float(max_closure_error)
        self._closure_limit = self.max_closure_error
        self._zeros = np.zeros(4)
        options = dict(backend_options or {})
        # 'human' opens the PyBullet GUI when there is a display; headless it renders nothing.
        self._human_window = render_mode == "human" and display_available()
        if self._human_window:
            options["gui"] = True
        self.backend_name = backend
        warm_up()  # kernels loaded before any backend exists (a real rig's watchdog is 5 ms)
        self.backend: Backend = make_backend(backend, self.plant, self.dt, substeps, **options)
        self._build_spaces()
        # Per-episode constants, so that step() only indexes arrays.
        ref = self.reference
        self._ref_block = np.concatenate([ref.q, ref.dq, ref.ddq], axis=1)
        self._peak = self.description.peak_torque
        self._steps = ref.steps
        w = self.reward_weights
        self._weights = (w.tracking * DEG2, w.sync * DEG2, w.effort)
        fault = self.disturbances.fault
        self._fault_joint = fault.joint if fault is not None else -1
        self._fault_start = fault.start if fault is not None else math.inf
        self._fault_scale = fault.scale if fault is not None else 1.0
        self._lower, self._upper = self.description.joint_lower, self.description.joint_upper
        s = self.safety
        self._command_params = np.array(
            [self._peak, self._fault_scale, s.torque, s.lower, s.upper, s.velocity]
        )
        sensors = self._sensors
        diff_dt = self.dt if sensors.velocity_from_difference else 0.0
        self._sense_params = np.array(
            [sensors.resolution, diff_dt, self._closure_limit, self._lower, self._upper]
        )
        # at reset the velocity is not differenced (there is no previous sample)
        self._reset_sense_params = self._sense_params.copy()
        self._reset_sense_params[1] = 0.0
        self._obs_bounds = np.stack((self._obs_low, self._obs_high))
        self._path = ref.x[:: max(1, len(ref.x) // 200)]
        self._k = -1
        self._closed = False

    # ---- spaces ------------------------------------------------------------------------
    def _build_spaces(self) -> None:
        d = self.description
        span = d.joint_upper - d.joint_lower
        q_lo, q_hi = d.joint_lower - 0.5, d.joint_upper + 0.5
        v = 2.0 * d.max_joint_velocity
        low = np.concatenate(
            [
                [q_lo] * 4,
                [-v] * 4,
                [q_lo] * 4,
                [-v] * 4,
                [-1e4] * 4,
                [-span - 1] * 4,
                [-2 * span - 2] * 4,
            ]
        )
        high = np.concatenate(
            [
                [q_hi] * 4,
                [v] * 4,
                [q_hi] * 4,
                [v] * 4,
                [1e4] * 4,
                [span + 1] * 4,
                [2 * span + 2] * 4,
            ]
        )
        self.observation_space = gym.spaces.Box(
            low.astype(np.float32), high.astype(np.float32), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._obs_low, self._obs_high = self.observation_space.low, self.observation_space.high

    # ---- gymnasium API -----------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start on the reference: q = q_d(0), dq = q_d_dot(0). ``seed`` seeds the sensors."""
        super().reset(seed=seed)
        if self._closed:
            raise RuntimeError("reset() called on a closed Delta4Track environment")
        ref = self.reference
        q0, dq0 = ref.q[0], ref.dq[0]
        pose0 = ref.x[0]
        if self.disturbances.ripple_phase is None and any(self.plant.ripple_amplitude):
            phases = tuple(self.np_random.uniform(0.0, 2.0 * math.pi, 4).tolist())
            self.plant = dataclasses.replace(self.plant, ripple_phase=phases)
            self.backend.plant = self.plant
        if self.plant.description is not self.description:  # model error: the truth differs
            pose0, _ = kinematics.forward(self.plant.description, q0, pose0)
        self.backend.reset(q0, dq0, pose0)
        self._k = 0
        self._t = 0.0
        self._ended = False
        q, dq = self.backend.joint_state()
        q_noise, dq_noise = self._sensor_noise()
        obs, e, eps, _, _, _, self._q_meas, self._dq_meas, _, _ = sense(
            q,
            dq,
            q_noise,
            dq_noise,
            q,
            self._ref_block[0],
            self._obs_bounds,
            self._reset_sense_params,
            0.0,
            self._zeros,
        )
        info = {
            "t": 0.0,
            "tracking_error": e,
            "sync_error": eps,
            "closure_error_m": self.backend.closure_error(),
        }
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one normalized torque command for one control period.

        A wrong shape or a non-finite entry raises ValueError before anything is stepped;
        finite values outside [-1, 1] are clipped to exactly the bound and flagged in
        ``info["action_clipped"]``.
        """
        if self._k < 0:
            raise RuntimeError("step() called before reset(): call env.reset() first")
        if self._k >= self._steps or self._ended:
            raise RuntimeError("step() called after the episode ended: call env.reset()")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,):
            raise ValueError(f"action must have shape (4,), got {a.shape}")
        t = self._t
        fault_joint = self._fault_joint if t >= self._fault_start else -1
        clipped, tau, status, flags = command(
            a, fault_joint, self._q_meas, self._dq_meas, self._command_params
        )
        if status == STATUS_NONFINITE:
            raise ValueError(f"action must be finite, got {a.tolist()}")
        backend = self.backend
        try:
            backend.step(tau)
        except PhysicsError as exc:  # the analytic model reports a diverged robot this way
            return self._broken(str(exc), tau)
        k = self._k = self._k + 1
        self._t = t = k * self.dt
        q, dq = backend.joint_state()
        closure = backend.closure_error()
        q_noise, dq_noise = self._sensor_noise()
        obs, e, eps, e2, eps2, a2, q_meas, dq_meas, code, joint = sense(
            q,
            dq,
            q_noise,
            dq_noise,
            self._q_meas,
            self._ref_block[k],
            self._obs_bounds,
            self._sense_params,
            0.0 if closure is None else closure,
            clipped,
        )
        self._q_meas, self._dq_meas = q_meas, dq_meas
        w_track, w_sync, w_effort = self._weights
        r_track = -w_track * e2
        r_sync = -w_sync * eps2
        r_effort = -w_effort * a2
        info: dict[str, Any] = {
            "t": t,
            "tracking_error": e,
            "sync_error": eps,
            "closure_error_m": closure,
            "reward_tracking": r_track,
            "reward_sync": r_sync,
            "reward_effort": r_effort,
            "action_clipped": status == FLAG_CLIPPED,
            "safety_flags": flags,
            "torque": tau,
        }
        terminated = code != TERM_NONE
        if terminated:
            info["termination_reason"] = self._reason(code, joint, q, closure)
            self._ended = True
        truncated = not terminated and k >= self._steps
        reward = r_track + r_sync + r_effort
        return obs, reward if reward > -1e12 else -1e12, terminated, truncated, info

    def _sensor_noise(self) -> tuple[np.ndarray, np.ndarray]:
        sensors = self._sensors
        if not (sensors.angle_std or sensors.velocity_std):
            return self._zeros, self._zeros
        rng = self.np_random
        q_noise = rng.normal(0.0, sensors.angle_std, 4) if sensors.angle_std else self._zeros
        dq_noise = rng.normal(0.0, sensors.velocity_std, 4) if sensors.velocity_std else self._zeros
        return q_noise, dq_noise

    def _broken(self, reason: str, tau: np.ndarray):
        """End the episode on a backend that reports a diverged simulation."""
        self._ended = True
        self._k += 1
        self._t = self._k * self.dt
        obs = np.clip(np.zeros(28, dtype=np.float32), self._obs_low, self._obs_high)
        info = {
            "t": self._t,
            "termination_reason": reason,
            "torque": tau,
            "tracking_error": np.full(4, np.nan),
            "sync_error": np.full(4, np.nan),
            "closure_error_m": None,
        }
        return obs, -1e12, True, False, info

    def _reason(self, code: int, joint: int, q: np.ndarray, closure: float | None) -> str:
        if code == TERM_NONFINITE:
            return f"non-finite joint state (joint {joint + 1})"
        if code == TERM_CLOSURE:
            return (
                f"loop-closure error {closure * 1e3:.3f} mm above "
                f"{self.max_closure_error * 1e3:g} mm"
            )
        return f"joint {joint + 1} limit hit (q = {math.degrees(q[joint]):.2f} deg)"

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array":
            width, height = self.render_size
            return self.backend.render(width, height, self._path)
        if self.render_mode == "human" and self._human_window:
            if not getattr(self, "_viewer_open", False):
                self.backend.open_viewer(self._path)
                self._viewer_open = True
            return None
        return None

    def close(self) -> None:
        """Release the backend. Calling it twice is a no-op."""
        if not self._closed:
            self._closed = True
            self.backend.close()
        super().close()
