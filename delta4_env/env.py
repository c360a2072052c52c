"""The delta4 environment: a task (:mod:`delta4_env.tasks`) composed with a backend.

``Delta4Env(task="track", ...)`` serves every registered task's Gymnasium id
(``Delta4Track-v0``, ``Delta4Reach-v0``, ...); :class:`Delta4TrackEnv` is the tracking task with
its options as positional-friendly keywords.

Action: normalized joint torque commands in [-1, 1]^4 (times the drive's peak torque, N*m).
Observation: float32, the layout of :mod:`delta4_env.observation`, measured through the sensor
model (on a simulated backend only: a real robot brings its own sensors). Reward and the task's
own end conditions: the task's. The env ends an episode (``terminated``) when the simulation
breaks (loop-closure error above ``max_closure_error``, a non-finite state, a backend that
reports a diverged model or a stopped robot) or a joint leaves its limits, with
``info["termination_reason"]``; ``truncated`` at the end of the task's reference.

``timing`` (:mod:`delta4_env.timing_model`): ``"ideal"`` (the simulators' convention) or
``"serial"`` (a law on the host over the delta4 protocol: it acts on the state one period old,
scored at that state's instant), a simulated backend only. ``info["measured_q"]`` and
``info["scored_row"]``: the sensor model's angles and the reference row of their instant (what a
rig scores; docs/hil-agreement.md).

Per step the env runs two numba kernels (:mod:`delta4_env._kernels`: command limits, then
sensing, observation and termination), the backend's step, and the task's reward; everything
that depends only on the episode is prepared at reset.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from delta4_env import description as description_mod
from delta4_env import disturbances as dist_mod
from delta4_env import kinematics, observation, presets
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
from delta4_env.actuators import DriveChain
from delta4_env.actuators import warm_up as warm_up_drive
from delta4_env.backends import DEFAULT_BACKEND, Backend, make_backend
from delta4_env.description import RobotDescription
from delta4_env.env_copy import CopyByReplay
from delta4_env.errors import BackendError, PhysicsError
from delta4_env.plant_spec import episode_plant
from delta4_env.safety import SafetyLimits
from delta4_env.tasks import DEFAULT_TASK, Task, make_task
from delta4_env.tasks.track import RewardWeights
from delta4_env.timing_model import DEFAULT_TIMING, StateDelay, TimingModel, errors_at, timing_model
from delta4_env.trajectories import JointReference, Trajectory

RENDER_FPS = 30.0  # frames per second of delta4's own video recorder (delta4_env.video)


class Delta4Env(CopyByReplay, gym.Env):
    """A delta4 task on a backend; see the module docstring."""

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 1000}

    def __init__(
        self,
        task: str | Task = DEFAULT_TASK,
        *,
        control_hz: float = 1000.0,
        substeps: int = 1,
        backend: str = DEFAULT_BACKEND,
        disturbance: str | dist_mod.Disturbances = presets.DEFAULT_PRESET,
        fault: str | dist_mod.ActuatorFault | None = None,
        payload: float | None = None,
        description: RobotDescription | str | None = None,
        max_closure_error: float = 2e-3,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (480, 360),
        backend_options: dict[str, Any] | None = None,
        timing: str | TimingModel = DEFAULT_TIMING,
        **task_options: Any,
    ) -> None:
        super().__init__()
        # the constructor's arguments: a copy (deepcopy, pickle) is built from them
        self._spec: dict[str, Any] = {
            "task": task,
            "control_hz": control_hz,
            "substeps": substeps,
            "backend": backend,
            "disturbance": disturbance,
            "fault": fault,
            "payload": payload,
            "description": description,
            "max_closure_error": max_closure_error,
            "render_mode": render_mode,
            "render_size": render_size,
            "backend_options": backend_options,
            "timing": timing,
            **task_options,
        }
        self._episode: dict[str, Any] | None = None  # how the current episode was reset
        self._actions: list[np.ndarray] = []  # every valid action since (clipped, float64)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"unknown render_mode {render_mode!r}: use one of {self.metadata['render_modes']}"
            )
        if isinstance(control_hz, bool) or not (
            isinstance(control_hz, int | float) and math.isfinite(control_hz) and control_hz > 0
        ):
            raise ValueError(f"control_hz must be a positive number, got {control_hz!r}")
        if not (isinstance(max_closure_error, int | float) and max_closure_error > 0) or not (
            math.isfinite(max_closure_error)
        ):
            raise ValueError(f"max_closure_error must be > 0 m, got {max_closure_error!r}")
        self.render_mode = render_mode
        self.render_size = render_size
        self.dt = 1.0 / float(control_hz)
        # frames are made at the control rate: a plain RecordVideo plays in real time
        self.metadata = {**type(self).metadata, "render_fps": float(control_hz)}
        if isinstance(description, RobotDescription):
            self.description = description
        else:
            self.description = description_mod.load(description)
        self._spec["description"] = self.description  # immutable: no file read for a copy
        self.task: Task = make_task(task, self.description, self.dt, **task_options)
        base = presets.preset(disturbance)
        self.disturbances = base.with_fault(fault if fault is not None else base.fault)
        extra = self.task.default_payload if payload is None else payload
        if not (isinstance(extra, int | float) and math.isfinite(extra) and 0 <= extra <= 5):
            raise ValueError(f"payload must be a mass in kg within 0..5, got {extra!r}")
        if extra:
            self.disturbances = self.disturbances.with_payload(extra)
        self.plant = dist_mod.make_plant(self.description, self.disturbances)
        self.safety = SafetyLimits.from_description(self.description)
        self.max_closure_error = float(max_closure_error)
        self._zeros = np.zeros(4)
        self.backend_name = backend
        warm_up()  # kernels loaded before any backend exists (a real rig's watchdog is 5 ms)
        self.backend: Backend = make_backend(
            backend,
            self.plant,
            self.dt,
            substeps,
            render_mode=render_mode,
            **(backend_options or {}),
        )
        # a real robot (or its emulator) has its own sensors, drives and faults: none simulated
        own = self.backend.simulated
        self._drive = DriveChain(self.disturbances if own else dist_mod.Disturbances(), self.dt)
        if self._drive.active:
            warm_up_drive()
        self._sensors = dist_mod.SensorModel(self.description, self.disturbances)
        if not own:
            self._sensors = dist_mod.SensorModel.none()
        self.timing = timing_model(timing)
        if self.timing.state_delay and not own:
            raise ValueError(
                f"timing {self.timing.name!r} is a simulation of the link: a real robot "
                "(the serial backend) brings its own timing; use timing='ideal'"
            )
        self._delay = StateDelay(self.timing.state_delay)  # timing_model: the state's age
        self.observation_space = observation.space(self.description)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self._obs_bounds = np.stack((self.observation_space.low, self.observation_space.high))
        self._obs_low, self._obs_high = self.observation_space.low, self.observation_space.high
        self._peak = self.description.peak_torque
        fault = self.disturbances.fault if own else None
        self._fault_joint = fault.joint if fault is not None else -1
        self._fault_start = fault.start if fault is not None else math.inf
        self._fault_scale = fault.scale if fault is not None else 1.0
        s = self.safety
        self._command_params = np.array(
            [self._peak, self._fault_scale, s.torque, s.lower, s.upper, s.velocity]
        )
        sensors = self._sensors
        diff_dt = self.dt if sensors.velocity_from_difference else 0.0
        d = self.description
        self._sense_params = np.array(
            [sensors.resolution, diff_dt, self.max_closure_error, d.joint_lower, d.joint_upper]
        )
        # at reset the velocity is not differenced (there is no previous sample)
        self._reset_sense_params = self._sense_params.copy()
        self._reset_sense_params[1] = 0.0
        self._k = -1
        self._closed = False
        self._viewer_open = False

    # ---- the declared interface (read by evaluation, the CLI and the residual wrapper) ------
    @property
    def reference(self) -> JointReference:
        """The current episode's joint reference (the task's)."""
        return self.task.reference

    @property
    def trajectory(self) -> Trajectory | None:
        """The tracking task's trajectory (None for tasks without one)."""
        return getattr(self.task, "trajectory", None)

    @property
    def reward_weights(self) -> RewardWeights | None:
        """The tracking task's reward weights (None for other tasks)."""
        return getattr(self.task, "reward_weights", None)

    @property
    def duration(self) -> float:
        """Seconds of the current episode (of the first one before any reset)."""
        return self.reference.steps * self.dt

    # ---- gymnasium API -----------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start on the task's reference: q = q_d(0), dq = q_d_dot(0). ``seed`` seeds the task's
        draws, the plant's per-episode draws (ripple phases) and the sensors."""
        super().reset(seed=seed)
        if self._closed:
            raise RuntimeError("reset() called on a closed delta4 environment")
        self._episode = {
            "seed": seed,
            "options": options,
            "rng": self.np_random.bit_generator.state,
            "np_random_seed": self._np_random_seed,
        }
        self._actions = []
        return self._start(seed)

    def _start(self, seed: int | None) -> tuple[np.ndarray, dict[str, Any]]:
        """Everything of :meth:`reset` after seeding (a copy replays it from a saved RNG)."""
        # the plant's draws first (plant_spec.SEED_RULE): an emulated rig makes the same ones
        plant = episode_plant(self.plant, self.disturbances, self.np_random)
        ref = self.task.reset(self.np_random)
        q0, dq0, pose0 = ref.q[0], ref.dq[0], ref.x[0]
        if plant.description is not self.description:  # model error: the truth differs
            pose0, _ = kinematics.forward(plant.description, q0, pose0)
        self.backend.reset(q0, dq0, pose0, plant=plant, seed=seed, reference=ref)
        self._episode_plant = plant
        self._ref_block = np.concatenate([ref.q, ref.dq, ref.ddq], axis=1)
        self._steps = ref.steps
        self._k = 0
        self._t = 0.0
        self._ended = False
        self._drive.reset()
        q, dq = self.backend.joint_state()
        self._delay.reset(q, dq)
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

        A wrong shape, a complex/object dtype or a non-finite entry raises ValueError before
        anything is stepped; finite values outside [-1, 1] are clipped to exactly the bound and
        flagged in ``info["action_clipped"]``.
        """
        if self._k < 0 or self._closed:
            what = "on a closed delta4 environment" if self._closed else "before reset()"
            raise RuntimeError(f"step() called {what}: call env.reset() first")
        if self._k >= self._steps or self._ended:
            raise RuntimeError("step() called after the episode ended: call env.reset()")
        a = action if type(action) is np.ndarray and action.dtype.kind == "f" else _real(action)
        if a.shape != (4,):
            raise ValueError(f"action must have shape (4,), got {a.shape}")
        t = self._t
        fault_joint = self._fault_joint if t >= self._fault_start else -1
        clipped, tau, status, flags = command(
            a.astype(np.float64, copy=False),
            fault_joint,
            self._q_meas,
            self._dq_meas,
            self._command_params,
        )
        if status == STATUS_NONFINITE:
            raise ValueError(f"action must be finite, got {a.tolist()}")
        self._actions.append(clipped)  # a fresh array: what a copy replays
        backend = self.backend
        if self._drive.active:  # delay, analog gain/offset, torque lag (delta4_env.actuators)
            tau = self._drive(tau)
        try:
            backend.step(tau)
        except (PhysicsError, BackendError) as exc:  # a diverged model or a stopped robot
            return self._broken(str(exc), tau)
        k = self._k = self._k + 1
        self._t = t = k * self.dt
        q, dq = backend.joint_state()
        if self._delay:  # timing_model: the policy acts on an older state
            q, dq = self._delay(q, dq)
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
        lag = self._delay.periods or backend.state_delay
        if lag:  # a delayed state is scored at its own instant (timing_model)
            e, eps, e2, eps2 = errors_at(self._ref_block[k - lag, :4], q)
        reward, terms = self.task.reward(k, e2, eps2, a2, backend)
        info: dict[str, Any] = {
            "t": t,
            "tracking_error": e,
            "sync_error": eps,
            # what a rig can score, its encoders (the sensor model's angles), and the reference
            # row of the state's instant: evaluation.run_episode's measured RMSEs
            "measured_q": q_meas,
            "scored_row": k - lag,
            "closure_error_m": closure,
            "action_clipped": status == FLAG_CLIPPED,
            "safety_flags": flags,
            "torque": tau,
            **terms,
        }
        terminated = code != TERM_NONE
        if terminated:
            info["termination_reason"] = self._reason(code, joint, q, closure)
        else:
            reason = self.task.termination_reason(k, backend)
            if reason is not None:
                terminated = True
                info["termination_reason"] = reason
        self._ended = terminated
        truncated = not terminated and k >= self._steps
        return obs, reward, terminated, truncated, info

    def _sensor_noise(self) -> tuple[np.ndarray, np.ndarray]:
        sensors = self._sensors
        if not (sensors.angle_std or sensors.velocity_std):
            return self._zeros, self._zeros
        rng = self.np_random
        q_noise = rng.normal(0.0, sensors.angle_std, 4) if sensors.angle_std else self._zeros
        dq_noise = rng.normal(0.0, sensors.velocity_std, 4) if sensors.velocity_std else self._zeros
        return q_noise, dq_noise

    def _broken(self, reason: str, tau: np.ndarray):
        """End the episode on a backend that reports a diverged model or a stopped robot."""
        self._ended = True
        self._k += 1
        self._t = self._k * self.dt
        obs = np.clip(np.zeros(observation.SIZE, dtype=np.float32), self._obs_low, self._obs_high)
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
        """An RGB frame (rgb_array), or the backend's window (human, when it has one)."""
        if self.render_mode == "rgb_array":
            width, height = self.render_size
            return self.backend.render(width, height, self._path())
        if self.render_mode == "human" and not self._viewer_open:
            try:
                self.backend.open_viewer(self._path())
            except (NotImplementedError, BackendError):  # headless: renders nothing
                pass
            self._viewer_open = True
        return None

    def _path(self) -> np.ndarray | None:
        try:
            return self.task.path_points()
        except RuntimeError:  # before the first reset
            return None

    def close(self) -> None:
        """Release the backend. Calling it twice is a no-op."""
        if not self._closed:
            self._closed = True
            self.backend.close()
        super().close()


class Delta4TrackEnv(Delta4Env):
    """``Delta4Track-v0``: track ``trajectory`` (default: the paper's circle, eq 36).

    Options of the tracking task (:class:`delta4_env.tasks.track.TrackTask`): ``trajectory``,
    ``duration`` (default: the trajectory's period), ``reward_weights``; every other keyword
    is :class:`Delta4Env`'s.
    """

    def __init__(
        self,
        trajectory: str | Trajectory = "circle",
        duration: float | None = None,
        reward_weights: RewardWeights | dict[str, float] | None = None,
        **options: Any,
    ) -> None:
        super().__init__(
            "track",
            trajectory=trajectory,
            duration=duration,
            reward_weights=reward_weights,
            **options,
        )


def _real(action: Any) -> np.ndarray:
    """An action as a real array: complex, object, boolean and string dtypes are refused."""
    a = np.asarray(action)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"action must be real numbers, got dtype {a.dtype}")
    return a


__all__ = ["Delta4Env", "Delta4TrackEnv", "RewardWeights"]
