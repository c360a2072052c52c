#!/usr/bin/env python
"""Loop timing over the serial link: a 1 kHz PD hold through SerialBackend for N seconds.

By default starts ``delta4 hil`` (the MCU emulator) in a subprocess on a pseudo-terminal and
runs the host loop against it; ``--port`` uses an existing device instead (the real rig: the
robot is held where it is by a PD at ``--torque-scale`` of the peak torque). Prints the period
p50/p99/max, the round trip, overruns and missed replies; ``--json`` prints them as JSON.

    python scripts/hil_timing.py --seconds 5 --json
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
from delta4_env.hardware.host import SerialBackend


def start_emulator(args: argparse.Namespace) -> tuple[subprocess.Popen, str]:
    cmd = [sys.executable, "-m", "delta4_env.cli.main", "hil", "--backend", args.plant]
    cmd += ["--corrupt-frames", str(args.corrupt_frames), "--latency-ms", str(args.latency_ms)]
    n = 1000 if args.tolerant else args.watchdog_periods
    cmd += ["--watchdog-periods", str(n)]
    if args.busy_poll:
        cmd.append("--busy-poll")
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
    args = ap.parse_args(argv)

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
