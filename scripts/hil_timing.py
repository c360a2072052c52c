#!/usr/bin/env python
"""Loop timing over the serial link: a 1 kHz PD hold through SerialBackend for N seconds.

By default starts ``delta4 hil`` (the MCU emulator) in a subprocess on a pseudo-terminal and
runs the host loop against it; ``--port`` uses an existing device instead (the real rig: the
robot is held where it is by a PD at ``--torque-scale`` of the peak torque). Prints the period
p50/p99/max, the round trip, overruns and missed replies; ``--json`` prints them as JSON.

    python scripts/hil_timing.py --seconds 5 --json

``--episodes N`` instead runs N episodes of ``--controller`` through the env on the serial
backend against ``delta4 hil --mcu KIND --disturbance paper-rig`` (the spec's 5-period watchdog
and supervision), with the law on the host or on the MCU (``--on-mcu``); ``--stall-ms X``
SIGSTOPs this (host) process for X ms at ``--stall-at`` s into each episode. It prints per
episode: completed, tracking RMSE, the stop cause, and for an underrun the hold and ramp as
the MCU's reports timed them.

    python scripts/hil_timing.py --episodes 20 --mcu c --on-mcu --json
    python scripts/hil_timing.py --episodes 1 --mcu c --on-mcu --stall-ms 200 --json
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np

from delta4_env import description
from delta4_env.backends.serial.backend import SerialBackend
from delta4_env.errors import BackendError


def spawn_hil(options: list[str]) -> tuple[subprocess.Popen, str]:
    """``delta4 hil OPTIONS`` in a subprocess; (the process, its device path)."""
    cmd = [sys.executable, "-m", "delta4_env.cli.main", "hil", *options]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    line = proc.stdout.readline()
    if not line.startswith("device: "):
        proc.kill()
        raise SystemExit(f"hil_timing: the emulator did not start (got {line!r})")
    return proc, line.split(": ", 1)[1].strip()


def start_emulator(args: argparse.Namespace) -> tuple[subprocess.Popen, str]:
    options = ["--backend", args.plant]
    options += ["--corrupt-frames", str(args.corrupt_frames), "--latency-ms", str(args.latency_ms)]
    n = 1000 if args.tolerant else args.watchdog_periods
    options += ["--watchdog-periods", str(n)]
    if args.busy_poll:
        options.append("--busy-poll")
    return spawn_hil(options)


class StallAt:
    """A policy that, at step ``step`` of every episode, has a child process SIGSTOP this
    (host) process for ``ms`` milliseconds, then SIGCONT it."""

    def __init__(self, policy: object, step: int, ms: float) -> None:
        self.policy, self.step, self.ms, self.k = policy, step, ms, 0

    def reset(self) -> None:
        self.k = 0
        self.policy.reset()  # type: ignore[attr-defined]

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        if self.k == self.step:
            pid = os.getpid()
            subprocess.Popen(
                ["sh", "-c", f"kill -STOP {pid}; sleep {self.ms / 1000}; kill -CONT {pid}"]
            )
        self.k += 1
        return self.policy.predict(obs, state, episode_start, deterministic)  # type: ignore[attr-defined]


def _recover(env: object) -> None:
    """After a stopped episode: the link back and the e-stop the host sent cleared."""
    backend = env.backend  # type: ignore[attr-defined]
    for _attempt in range(10):
        try:
            if backend.state.name == "ERROR":
                backend.reconnect()
            if backend.mcu_state.name == "ESTOP":
                backend.clear_estop()
            return
        except BackendError as exc:
            print(f"hil_timing: recovering: {exc}", file=sys.stderr)


def run_episodes(args: argparse.Namespace) -> dict:
    """N episodes through the env (see the module doc)."""
    import baselines
    from delta4_env.env import Delta4TrackEnv
    from delta4_env.evaluation import core, run_episode

    proc, port = spawn_hil(
        ["--mcu", args.mcu, "--backend", args.plant, "--disturbance", "paper-rig",
         "--watchdog-periods", str(args.watchdog_periods)]
    )  # fmt: skip
    episodes = []
    env = Delta4TrackEnv(backend=f"serial:{port}", disturbance="paper-rig", duration=args.duration)
    try:
        base = core(env)
        policy = baselines.make(args.controller, dt=base.dt, description=base.description)
        if args.on_mcu:
            from delta4_env.backends.serial.onboard import on_mcu_policy

            policy = on_mcu_policy(policy, env.backend)
            env.backend.set_onboard_law(policy.law_params, lead=args.lead)
        if args.stall_ms > 0:
            policy = StallAt(policy, round(args.stall_at / base.dt), args.stall_ms)
        for ep in range(args.episodes):
            t0 = time.perf_counter()
            try:
                res = run_episode(env, policy, seed=ep)
            except BackendError as exc:  # the reset itself failed (e.g. during the approach)
                rec = {"episode": ep, "completed": False, "steps": 0, "reset_failed": str(exc)}
                episodes.append(rec)
                print(json.dumps(rec), file=sys.stderr)
                _recover(env)
                continue
            link = env.backend.diagnostics()
            run = getattr(env.backend, "_onboard", None)
            log = list(run.underrun_log) if run is not None else []
            if run is not None:
                run.underrun_log.clear()
            events = list(env.backend.mcu_events)
            rec = {
                "episode": ep,
                "completed": not res.terminated,
                "steps": res.steps,
                "tracking_rmse_deg": float(np.mean(res.tracking_rmse_deg)),
                "sync_rmse_deg": float(np.mean(res.sync_rmse_deg)),
                "termination_reason": res.termination_reason,
                "wall_s": round(time.perf_counter() - t0, 2),
                "link": link,
            }
            if log:
                t_hold = log[0][0]
                fault = [t for t, _s, fl in events if fl & 0x4000 and t >= t_hold]
                rec["underrun"] = {
                    "dry_ticks": len(log),
                    "torque_j1_per_dry_tick": [round(tau[0], 4) for *_x, tau in log],
                    "mcu_ms_per_dry_tick": [round((t - t_hold) * 1e-3, 3) for t, *_y in log],
                    "fault_after_dry_ms": round((fault[0] - t_hold) * 1e-3, 3) if fault else None,
                }
            episodes.append(rec)
            print(json.dumps({k: v for k, v in rec.items() if k != "link"}), file=sys.stderr)
            if res.terminated:
                _recover(env)
    finally:
        env.close()
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
    done = [e for e in episodes if e["completed"]]
    return {
        "mcu": args.mcu,
        "controller": args.controller,
        "on_mcu": args.on_mcu,
        "episodes": len(episodes),
        "completed": len(done),
        "tracking_rmse_deg_mean": float(np.mean([e["tracking_rmse_deg"] for e in done]))
        if done
        else None,
        "per_episode": episodes,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--port", default=None, help="an existing device (default: start the emulator)")
    ap.add_argument("--plant", default="integrator", choices=("integrator", "pybullet", "analytic"))
    ap.add_argument("--corrupt-frames", type=float, default=0.0)
    ap.add_argument("--latency-ms", type=float, default=0.0)
    ap.add_argument("--watchdog-periods", type=int, default=5, help="N: the spec's 5 periods")
    ap.add_argument(
        "--tolerant",
        action="store_true",
        help="emulator watchdog at 1000 periods so the run always completes; gaps longer than "
        "N periods are still counted (gaps_over_watchdog)",
    )
    ap.add_argument("--busy-poll", action="store_true", help="emulator spins (MCU-like latency)")
    ap.add_argument("--busy-wait", action="store_true", help="host spins while awaiting replies")
    ap.add_argument("--spin", type=float, default=3e-4, help="host spin before each boundary (s)")
    ap.add_argument("--torque-scale", type=float, default=0.2)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--episodes", type=int, default=0, help="run N env episodes instead")
    ap.add_argument("--mcu", default="python", choices=("python", "c", "thumb"))
    ap.add_argument("--controller", default="ssmc")
    ap.add_argument("--on-mcu", action="store_true", help="the law on the MCU (section 16)")
    ap.add_argument("--duration", type=float, default=None, help="episode length (s)")
    ap.add_argument("--stall-ms", type=float, default=0.0, help="SIGSTOP the host this long")
    ap.add_argument("--lead", type=int, default=200, help="--on-mcu: reference lead (ms)")
    ap.add_argument("--stall-at", type=float, default=5.0, help="... this far into the episode")
    args = ap.parse_args(argv)
    if args.episodes:
        res = run_episodes(args)
        print(json.dumps(res) if args.json else json.dumps(res, indent=1))
        return 0

    desc = description.load()
    proc = None
    port = args.port
    if port is None:
        proc, port = start_emulator(args)
    host = SerialBackend.from_port(
        port,
        desc,
        1e-3,
        reset_tolerance=None,
        torque_scale=args.torque_scale,
        busy_wait=args.busy_wait,
        spin=args.spin,
    )
    error = None
    try:
        host.reset(np.zeros(4), np.zeros(4), np.zeros(4))
        q0 = host.joint_state()[0]
        steps = round(args.seconds / host.control_dt)
        t0 = time.perf_counter()
        for _ in range(steps):
            q, dq = host.joint_state()
            host.step(20.0 * (q0 - q) - 0.5 * dq)
        wall = time.perf_counter() - t0
    except Exception as exc:  # reported, then the figures so far
        error = f"{type(exc).__name__}: {exc}"
        wall = float("nan")
    finally:
        stats = host.timing_stats(args.watchdog_periods)
        host.close()
        if proc is not None:
            proc.send_signal(signal.SIGTERM)
            proc.wait(10)
    stats.update(
        {
            "port": port,
            "emulator": proc is not None,
            "plant": args.plant if proc is not None else "rig",
            "seconds": args.seconds,
            "wall_s": round(wall, 3),
            "busy_wait": args.busy_wait,
            "busy_poll": args.busy_poll,
            "error": error,
        }
    )
    if args.json:
        print(json.dumps(stats))
    else:
        for k, v in stats.items():
            print(f"{k:>18}: {round(v, 4) if isinstance(v, float) else v}")
    return 1 if error else 0


if __name__ == "__main__":
    sys.exit(main())
