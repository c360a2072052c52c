#!/usr/bin/env python3
"""The sag and the stop's duration when the host dies mid-run, read from ``delta4 hil --log``.

    scripts/kill_host_sag.py --mcu c --brake real --out results/kill
    scripts/kill_host_sag.py --mcu c --brake none --kill-at 1.0 --json

Starts ``delta4 hil --mcu MCU --brake BRAKE --backend analytic --log F.csv``, points
``delta4 evaluate --backend serial:PATH --on-mcu`` at it (the law on the MCU, the host streaming
the reference), SIGKILLs the host ``--kill-at`` s after the run began (the first row of F.csv in
mode RUN; ``--from-launch`` counts from the host's start instead), waits ``--after`` s, stops
the emulator with SIGINT and reads F.csv: the trigger is the last row before the kill, the
stop starts at the first row in mode STOP, ends at the first row after it in mode OFF (servo
off, braked) or HOLD (a powered hold). Sag = largest joint deviation from the pose at the kill
(deg); settle = largest deviation after standstill from the standstill pose (deg); also the
time to standstill, the motor torque when the brake gripped and the peak torque rate.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STILL = 0.01  # rad/s


def read_log(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def measure(rows: list[dict], i0: int, period: float = 1e-3) -> dict:
    """Figures from the tick log, from row ``i0`` (the trigger) on. One row is one tick of the
    plant (``period`` s of physics): velocities and torque rates are taken per row, durations
    from ``time_s`` (the emulator's clock, which catches up late ticks in bursts)."""
    t = [float(r["time_s"]) for r in rows]
    q = [[float(r[f"q{j}"]) for j in range(1, 5)] for r in rows]
    tau = [[float(r[f"tau{j}"]) for j in range(1, 5)] for r in rows]
    q0 = q[i0]
    dev = lambda a, b: max(abs(x - y) for x, y in zip(a, b, strict=True))  # noqa: E731
    sag = math.degrees(max(dev(qk, q0) for qk in q[i0:]))
    moving = [k for k in range(i0 + 1, len(rows)) if dev(q[k], q[k - 1]) / period > STILL]
    last_move = moving[-1] if moving else i0
    still = last_move + 1 if last_move + 1 < len(rows) - 20 else None
    settle = math.degrees(max(dev(qk, q[still]) for qk in q[still:])) if still else None
    stop = [k for k in range(i0, len(rows)) if rows[k]["mode"] == "STOP"]
    end = None
    if stop:
        end = next(
            (k for k in range(stop[0], len(rows)) if rows[k]["mode"] in ("OFF", "HOLD")), None
        )
    grips = [
        k
        for k in range(i0 + 1, len(rows))
        if rows[k]["gripping"] == "1" and rows[k - 1]["gripping"] == "0"
    ]
    rate = max(
        (dev(tau[k], tau[k - 1]) / period for k in range(i0 + 1, len(rows))),
        default=0.0,
    )
    last = rows[-1]
    if still is None:
        ending = "moving"
    elif last["mode"] == "OFF" and last["gripping"] == "1":
        ending = "braked"
    elif last["mode"] in ("HOLD", "STOP"):
        ending = "powered hold"
    else:
        ending = "at rest, no torque, no brake"
    return {
        "end": ending,
        "trigger_t": t[i0],
        "trigger_mode": rows[i0]["mode"],
        "sag_deg": round(sag, 4),
        "settle_deg": None if settle is None else round(settle, 4),
        "standstill_s": None if still is None else round(t[still] - t[i0], 4),
        "stop_start_s": round(t[stop[0]] - t[i0], 4) if stop else None,
        "stop_end_s": round(t[end] - t[i0], 4) if end is not None else None,
        "stop_duration_s": round(t[end] - t[stop[0]], 4) if end is not None else None,
        "tau_at_grip": round(max(abs(x) for x in tau[grips[0]]), 4) if grips else None,
        "peak_rate": round(rate, 1),
        "end_state": last["state"],
        "end_mode": last["mode"],
        "end_brake": last["brake"],
        "end_gripping": last["gripping"] == "1",
        "ticks_logged": len(rows),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mcu", default="c", choices=("python", "c", "thumb"))
    p.add_argument("--brake", default="real", choices=("real", "none"))
    p.add_argument("--backend", default="analytic", help="delta4 hil --backend (default analytic)")
    p.add_argument("--controller", default="pid")
    p.add_argument("--kill-at", type=float, default=1.0, help="s after the run began (default 1)")
    p.add_argument("--from-launch", action="store_true", help="count --kill-at from launch")
    p.add_argument("--after", type=float, default=2.0, help="s logged after the kill (default 2)")
    p.add_argument("--out", type=Path, help="directory for F.csv and the logs (default: a temp)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="kill-host-"))
    out.mkdir(parents=True, exist_ok=True)
    log = out / "F.csv"
    delta4 = [sys.executable, "-m", "delta4_env.cli.main"]
    hil_cmd = [
        *delta4, "hil", "--mcu", args.mcu, "--brake", args.brake,
        "--backend", args.backend, "--log", str(log),
    ]  # fmt: skip
    hil_err = open(out / "hil.stderr", "w")  # noqa: SIM115
    hil = subprocess.Popen(hil_cmd, stdout=subprocess.PIPE, stderr=hil_err, text=True)
    try:
        line = hil.stdout.readline()  # type: ignore[union-attr]
        if not line.startswith("device: "):
            raise SystemExit(f"delta4 hil did not print its device: {line!r}")
        dev = line.split(":", 1)[1].strip()
        host_cmd = [
            *delta4, "evaluate", "--backend", f"serial:{dev}", "--on-mcu",
            "--controller", args.controller, "--clear-estop", "--json",
        ]  # fmt: skip
        host_log = open(out / "host.log", "w")  # noqa: SIM115
        t_launch = time.monotonic()
        host = subprocess.Popen(host_cmd, stdout=host_log, stderr=subprocess.STDOUT)
        deadline = t_launch + 120.0
        if args.from_launch:
            time.sleep(args.kill_at)
        else:  # wait for the run to begin in the tick log, then kill_at s of emulator time
            t_run = None
            while time.monotonic() < deadline and host.poll() is None:
                time.sleep(0.01)
                rows = read_log(log) if log.exists() else []
                run = next((r for r in rows if r["mode"] == "RUN"), None)
                if run is not None:
                    t_run = float(run["time_s"])
                    break
            if t_run is None:
                raise SystemExit(f"the host never started a run (see {out / 'host.log'})")
            while time.monotonic() < deadline:  # the log is flushed every 0.1 s of ticks
                rows = read_log(log)
                if rows and float(rows[-1]["time_s"]) >= t_run + args.kill_at - 0.1:
                    break
                time.sleep(0.005)
            time.sleep(0.1)
        if host.poll() is not None:
            raise SystemExit(f"the host ended before the kill (rc {host.returncode})")
        rows = read_log(log)  # the kill in emulator time: the last flushed row + time since
        t_kill = float(rows[-1]["time_s"]) + (time.time() - log.stat().st_mtime)
        os.kill(host.pid, signal.SIGKILL)
        host.wait()
        t_kill_wall = time.monotonic()
        time.sleep(args.after)
    finally:
        if hil.poll() is None:
            hil.send_signal(signal.SIGINT)
            try:
                hil.wait(10)
            except subprocess.TimeoutExpired:
                hil.kill()
    rows = read_log(log)
    times = [float(r["time_s"]) for r in rows]
    i_kill = max(k for k in range(len(rows)) if times[k] <= t_kill)
    res = {"from_kill": measure(rows, i_kill)}
    stop = next((k for k in range(i_kill, len(rows)) if rows[k]["mode"] == "STOP"), None)
    if stop is not None:  # the MCU's trigger: the last tick before the controlled stop
        res["from_stop_trigger"] = measure(rows, max(stop - 1, 0))
    res.update(
        mcu=args.mcu,
        brake=args.brake,
        backend=args.backend,
        controller=args.controller,
        kill_at_s=args.kill_at,
        kill_from="launch" if args.from_launch else "run start",
        log=str(log),
        wall_after_kill_s=round(time.monotonic() - t_kill_wall, 2),
    )
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            if isinstance(v, dict):
                print(f"{k}:")
                for k2, v2 in v.items():
                    print(f"  {k2:18} {v2}")
            else:
                print(f"{k:18} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
