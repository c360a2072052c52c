#!/usr/bin/env python
"""Simulation against the rig in software: the same plant through ``delta4 hil`` and in the env.

For each MCU (python, c, thumb), law placement (on the MCU, on the host) and plant
(``paper-rig``, ``none``): ``delta4 hil --mcu M --disturbance P`` in a subprocess (a pty, as a
user runs it), one episode of ``--controller`` on ``--trajectory`` for ``--duration`` s, seed
``--seed``, through the serial backend; and the same episode in simulation: the law on the MCU
against the ``ideal`` timing, the law on the host against the ``serial`` timing model (and the
``ideal`` one, the cost of the host's loop). Prints (or writes, ``--out FILE.json``) one row
per case: tracking and sync RMSE (deg, means over joints and pairs) of both and their ratios.

    python scripts/hil_agreement.py --doc docs/hil-agreement-table.md   # the 12 rows of issue 20
    python scripts/hil_agreement.py --mcu c --law mcu --plant paper-rig --repeat 3
    python scripts/hil_agreement.py --mcu c --law mcu --plant paper-rig --burners 2

The simulation is the hil plant's: the preset with the MCU's own encoders
(``emulated_sensors``: ``none`` has perfect sensors, an MCU cannot), starting where the serial
backend's approach ends (``lead_in``), scored on the encoders as a rig is (the ``measured``
RMSEs), with the ``serial`` timing model for a law on the host. ``--burners N`` runs N
``nice -n 19`` CPU burners beside every hil run (the on-MCU figure must not move).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from typing import Any

import numpy as np
from hil_timing import spawn_hil  # scripts/: the same start of delta4 hil

import baselines
from delta4_env import presets
from delta4_env.app.emulation.plant import emulated_sensors
from delta4_env.backends.serial.onboard import on_mcu_policy
from delta4_env.env import Delta4TrackEnv
from delta4_env.evaluation import run_episode
from delta4_env.trajectories import LEAD_IN

MCUS = ("python", "c", "thumb")
LAWS = ("mcu", "host")
PLANTS = ("paper-rig", "none")


def episode(env: Delta4TrackEnv, controller: str, seed: int, on_mcu: bool) -> dict[str, Any]:
    policy = baselines.make_from_spec(controller, env.dt, env.description, None)
    if on_mcu:
        policy = on_mcu_policy(policy, env.backend)
    r = run_episode(env, policy, seed=seed)
    out = {
        # what a rig can score: its encoders (over the serial backend the same as the truth)
        "tracking_deg": r.mean_measured_tracking_deg,
        "sync_deg": r.mean_measured_sync_deg,
        "true_tracking_deg": r.mean_tracking_deg,
        "true_sync_deg": r.mean_sync_deg,
        "steps": r.steps,
        "terminated": r.terminated,
        "termination_reason": r.termination_reason,
    }
    link = env.backend.diagnostics()
    if link:
        out["link"] = link
    return out


def simulate(args: argparse.Namespace, plant: str, timing: str) -> dict[str, Any]:
    # the plant with the MCU's own sensors (emulated_sensors: ``none`` has perfect ones)
    dist = emulated_sensors(presets.preset(plant))
    # and starting where the serial backend's approach ends: its lead-in onto the moving start
    env = Delta4TrackEnv(
        trajectory=args.trajectory,
        duration=args.duration,
        disturbance=dist,
        timing=timing,
        lead_in=LEAD_IN,
    )
    try:
        return episode(env, args.controller, args.seed, False)
    finally:
        env.close()


def on_hil(args: argparse.Namespace, mcu: str, law: str, plant: str) -> dict[str, Any]:
    options = ["--mcu", mcu, "--disturbance", plant, "--seed", str(args.seed)]
    proc, device = spawn_hil([*options, "--watchdog-periods", str(args.watchdog_periods)])
    try:
        # the lead-in in the episode, as in the simulation: under the episode's law (on the
        # host too), not under the backend's approach (it then ends at rest, the lead-in's start)
        env = Delta4TrackEnv(
            trajectory=args.trajectory,
            duration=args.duration,
            disturbance=plant,
            backend=f"serial:{device}",
            lead_in=LEAD_IN,
        )
        try:
            return episode(env, args.controller, args.seed, law == "mcu")
        finally:
            env.close()
    finally:
        proc.terminate()
        proc.wait(10)


def ratio(a: float, b: float) -> float:
    return float(a / b) if b else float("nan")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--mcu", nargs="+", default=list(MCUS), choices=MCUS)
    ap.add_argument("--law", nargs="+", default=list(LAWS), choices=LAWS)
    ap.add_argument("--plant", nargs="+", default=list(PLANTS))
    ap.add_argument("--controller", default="ssmc")
    ap.add_argument("--trajectory", default="circle")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=1, help="hil runs per case (the spread)")
    ap.add_argument(
        "--watchdog-periods",
        type=int,
        default=50,
        help="the emulated MCU's torque watchdog (default 50: a shared machine's host stalls "
        "must not end a measurement; the figures do not depend on it unless it trips)",
    )
    ap.add_argument("--burners", type=int, default=0, help="CPU burners beside the hil runs")
    ap.add_argument("--doc", default=None, metavar="FILE.md", help="write the table here")
    ap.add_argument("--json", action="store_true", help="print the rows as one JSON object")
    ap.add_argument("--out", default=None, metavar="FILE.json", help="also write them here")
    args = ap.parse_args()

    burners = [
        subprocess.Popen(["nice", "-n", "19", sys.executable, "-c", "while 1: pass"])
        for _ in range(args.burners)
    ]
    try:
        record = measure(args)
    finally:
        for b in burners:  # ours, by pid
            b.kill()
            b.wait()
    record["burners"] = args.burners
    if args.out:
        with open(args.out, "w") as f:
            json.dump(record, f, indent=1, default=_plain)
    if args.doc:
        with open(args.doc, "w") as f:
            f.write(table(record, " ".join(sys.argv[1:])))
    if args.json:
        json.dump(record, sys.stdout, default=_plain)
        sys.stdout.write("\n")
    return 0


def measure(args: argparse.Namespace) -> dict[str, Any]:
    load0 = os.getloadavg()
    sims: dict[tuple[str, str], dict[str, Any]] = {}
    rows = []
    for plant in args.plant:
        for law in args.law:
            timing = "ideal" if law == "mcu" else "serial"
            for t in {timing, "ideal"}:
                if (plant, t) not in sims:
                    sims[plant, t] = simulate(args, plant, t)
            sim = sims[plant, timing]
            for mcu in args.mcu:
                runs = [on_hil(args, mcu, law, plant) for _ in range(args.repeat)]
                hil = runs[0]
                row = {
                    "mcu": mcu,
                    "law": law,
                    "plant": plant,
                    "timing": timing,
                    "sim_tracking_deg": sim["tracking_deg"],
                    "sim_sync_deg": sim["sync_deg"],
                    "sim_true_tracking_deg": sim["true_tracking_deg"],
                    "sim_true_sync_deg": sim["true_sync_deg"],
                    "sim_ideal_tracking_deg": sims[plant, "ideal"]["tracking_deg"],
                    "sim_ideal_sync_deg": sims[plant, "ideal"]["sync_deg"],
                    "hil_tracking_deg": hil["tracking_deg"],
                    "hil_sync_deg": hil["sync_deg"],
                    "tracking_ratio": ratio(hil["tracking_deg"], sim["tracking_deg"]),
                    "sync_ratio": ratio(hil["sync_deg"], sim["sync_deg"]),
                    "hil_runs": [(r["tracking_deg"], r["sync_deg"]) for r in runs],
                    "hil_terminated": any(r["terminated"] for r in runs),
                    "hil_steps": hil["steps"],
                    "hil_reason": hil["termination_reason"],
                    "hil_link": hil.get("link"),
                }
                rows.append(row)
                if not args.json:
                    print(
                        f"{mcu:6s} law on {law:4s} {plant:10s} sim({timing}) "
                        f"{row['sim_tracking_deg']:.4f} / {row['sim_sync_deg']:.4f}   hil "
                        f"{row['hil_tracking_deg']:.4f} / {row['hil_sync_deg']:.4f}   ratio "
                        f"{row['tracking_ratio']:.4f} / {row['sync_ratio']:.4f}"
                        + (
                            "   runs " + " ".join(f"{a:.4f}/{b:.4f}" for a, b in row["hil_runs"])
                            if args.repeat > 1
                            else ""
                        ),
                        flush=True,
                    )
    return {
        "controller": args.controller,
        "trajectory": args.trajectory,
        "duration_s": args.duration,
        "seed": args.seed,
        "load_before": load0,
        "load": os.getloadavg(),
        "when": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "commit": _commit(),
        "rows": rows,
    }


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        )
        dirty = subprocess.run(["git", "status", "--porcelain", "-uno"], capture_output=True)
        return out.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def table(record: dict[str, Any], argv: str) -> str:
    """The rows as a markdown table (6 significant digits: what 'identical' is checked at)."""
    lines = [
        f"<!-- written by scripts/hil_agreement.py {argv} -->",
        f"{record['controller']} on {record['trajectory']}, {record['duration_s']:g} s, seed "
        f"{record['seed']}; commit {record['commit']}, {record['when']}, load average "
        f"{record['load_before'][0]:.2f} -> {record['load'][0]:.2f} (2 cores), "
        f"{record['burners']} CPU burners beside.",
        "",
        "| MCU | law on | plant | sim timing | sim tracking | sim sync | hil tracking | hil sync "
        "| ratio tracking | ratio sync | hil run |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in record["rows"]:
        lines.append(
            f"| {r['mcu']} | {r['law']} | {r['plant']} | {r['timing']} "
            f"| {r['sim_tracking_deg']:.6g} | {r['sim_sync_deg']:.6g} "
            f"| {r['hil_tracking_deg']:.6g} | {r['hil_sync_deg']:.6g} "
            f"| {r['tracking_ratio']:.4f} | {r['sync_ratio']:.4f} | {_run(r)} |"
        )
    lines += [
        "",
        "RMSEs in degrees, means over the joints and the pairs, on the encoders (the MCU's "
        "counts; the simulation's sensor model). Host-loop figures of the law-on-the-host rows "
        "(overruns, missed replies) are in the JSON (`--out`).",
        "",
    ]
    return "\n".join(lines)


def _run(r: dict[str, Any]) -> str:
    """How the hil episode went: its steps, why it ended early, the host loop's overruns."""
    out = f"{r['hil_steps']} steps"
    if r.get("hil_reason"):
        out += f", ended: {r['hil_reason']}"
    link = r.get("hil_link") or {}
    if r["law"] == "host" and link:
        out += (
            f"; host loop: {link.get('overruns')} overruns, {link.get('missed_replies')} "
            f"missed replies, period p99 {link.get('host_period_p99_ms')} ms"
        )
    return out


def _plain(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(type(x).__name__)


if __name__ == "__main__":
    sys.exit(main())
