"""``delta4 perf``: how fast the simulation runs (a benchmark, not a timed test).

Measures, for one backend at the default settings (1 kHz control, the default disturbance
preset, the paper circle):

- ``raw_physics_steps_per_s``: the model alone, the backend's physics step with torques
  replayed from a recorded run (PyBullet: ``setJointMotorControlArray`` + ``stepSimulation``);
- ``env_steps_per_s``: ``Delta4Track-v0`` with a joint PD controller in the loop;
- ``real_time_factor``: env steps/s divided by the control rate;
- ``vector_steps_per_s``: env steps/s summed over a 2-process ``AsyncVectorEnv`` (the analytic
  backend reports robot-steps/s of one batched process instead, see its docs).

``--json`` prints one object: {"backend", "control_hz", "raw_physics_steps_per_s",
"env_steps_per_s", "real_time_factor", "vector_envs", "vector_steps_per_s", ...}.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
from numba import njit

from delta4_env import description as description_mod
from delta4_env.backends import DEFAULT_BACKEND
from delta4_env.description import RobotDescription


@njit(cache=True)
def _pd(obs: np.ndarray, kp: float, kd: float) -> np.ndarray:
    flat = obs.reshape(-1, 28)
    out = np.empty((flat.shape[0], 4))
    for r in range(flat.shape[0]):
        for j in range(4):
            a = kp * flat[r, 20 + j] + kd * (flat[r, 12 + j] - flat[r, 4 + j])
            out[r, j] = min(1.0, max(-1.0, a))
    return out


class JointPD:
    """A lean joint PD on the observation: the paper's PID gains without the integral, in the
    same units reading (volts per degree, +-8 V = the rated torque). Compiled, so that
    ``delta4 perf`` measures the environment, not the controller's numpy overhead."""

    def __init__(self, description: RobotDescription, kp_deg: float = 40.0, kd_deg: float = 0.2):
        d = description
        # volts per degree -> normalized action: +-full-scale volts = +-full-scale torque
        fraction = d.command_full_scale_torque / d.peak_torque
        scale = math.degrees(1.0) / d.command_full_scale_volts * fraction
        self.kp, self.kd = kp_deg * scale, kd_deg * scale

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        out = _pd(np.ascontiguousarray(obs), self.kp, self.kd)
        return out[0] if obs.ndim == 1 else out


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("perf", help="simulation speed: raw physics, env, real-time factor, vector")
    from delta4_env.cli.common import add_backend_argument, add_description_argument

    add_backend_argument(p)
    add_description_argument(p)
    p.add_argument(
        "--steps",
        type=int,
        default=10000,
        help="steps per measurement, in 5 interleaved blocks (default %(default)s)",
    )
    p.add_argument("--disturbance", default="paper-rig", help="preset (default %(default)s)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(run=run)


def _env_block(env, policy: JointPD, steps: int) -> tuple[float, list[np.ndarray]]:
    """Env steps/s over ``steps`` steps of the circle from reset, and the torques applied."""
    obs, _ = env.reset(seed=0)
    torques = []
    start = time.perf_counter()
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(policy(obs))
        torques.append(info["torque"])
        if term or trunc:
            obs, _ = env.reset()
    return steps / (time.perf_counter() - start), torques


def _raw_block(env, torques: list[np.ndarray]) -> float:
    """The model alone: the same torques replayed from the same start, physics only."""
    backend = env.unwrapped.backend
    env.reset(seed=0)
    physics_step = getattr(backend, "physics_step", backend.step)
    start = time.perf_counter()
    for tau in torques:
        physics_step(tau)
    return len(torques) / (time.perf_counter() - start)


def _rates(env, policy: JointPD, steps: int, blocks: int = 5) -> tuple[float, float]:
    """(env, raw) steps/s: medians over interleaved blocks, so that a load change on a shared
    machine hits both figures alike."""
    _env_block(env, policy, 200)  # warm-up (numba kernels, caches)
    env_rates, raw_rates = [], []
    per_block = max(100, steps // blocks)
    for _ in range(blocks):
        rate, torques = _env_block(env, policy, per_block)
        env_rates.append(rate)
        raw_rates.append(_raw_block(env, torques))
    return float(np.median(env_rates)), float(np.median(raw_rates))


def _vector_rate(
    backend: str, disturbance: str, steps: int, n_envs: int = 2, description: str | None = None
) -> float:
    import gymnasium as gym

    def make():
        import delta4_env  # noqa: F401  (registers the id in the worker)

        return gym.make(
            "delta4_env:Delta4Track-v0",
            backend=backend,
            disturbance=disturbance,
            description=description,
        )

    vec = gym.vector.AsyncVectorEnv(
        [make] * n_envs, autoreset_mode=gym.vector.AutoresetMode.NEXT_STEP
    )
    policy = JointPD(description_mod.load(description))
    try:
        obs, _ = vec.reset(seed=0)
        for _ in range(100):
            obs, *_ = vec.step(policy(obs))
        start = time.perf_counter()
        for _ in range(steps):
            obs, *_ = vec.step(policy(obs))
        return n_envs * steps / (time.perf_counter() - start)
    finally:
        vec.close()


def measure(
    backend: str = DEFAULT_BACKEND,
    steps: int = 10000,
    disturbance: str = "paper-rig",
    description: str | None = None,
) -> dict[str, object]:
    """All figures of ``delta4 perf`` as a dict (the JSON contract)."""
    from delta4_env.env import Delta4TrackEnv

    if steps < 100:
        raise ValueError(f"--steps must be >= 100, got {steps}")
    env = Delta4TrackEnv(backend=backend, disturbance=disturbance, description=description)
    try:
        env_rate, raw_rate = _rates(env, JointPD(env.description), steps)
        control_hz = 1.0 / env.dt
    finally:
        env.close()
    if backend == "analytic":
        from delta4_env.backends.analytic import batched_steps_per_second

        vector_envs, vector_rate = 256, batched_steps_per_second(256)
    else:
        vector_envs, vector_rate = (
            2,
            _vector_rate(backend, disturbance, max(steps // 2, 100), description=description),
        )
    out = {
        "backend": backend,
        "control_hz": control_hz,
        "raw_physics_steps_per_s": round(raw_rate, 1),
        "env_steps_per_s": round(env_rate, 1),
        "real_time_factor": round(env_rate / control_hz, 3),
        "vector_envs": vector_envs,
        "vector_steps_per_s": round(vector_rate, 1),
        "env_to_raw_ratio": round(env_rate / raw_rate, 3),
        "disturbance": disturbance,
        "steps": steps,
    }
    return out


def run(args: argparse.Namespace) -> int:
    result = measure(args.backend, args.steps, args.disturbance, args.description)
    if args.json:
        json.dump(result, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"backend {result['backend']} at {result['control_hz']:g} Hz ({args.disturbance})")
    print(f"  raw physics      {result['raw_physics_steps_per_s']:>12,.0f} steps/s")
    print(
        f"  env + PD         {result['env_steps_per_s']:>12,.0f} steps/s "
        f"({result['env_to_raw_ratio']:.2f} x raw, {result['real_time_factor']:.2f} x real time)"
    )
    print(f"  vector ({result['vector_envs']})     {result['vector_steps_per_s']:>12,.0f} steps/s")
    return 0
