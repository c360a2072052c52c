"""The residual on the MCU against simulation: ``delta4 hil`` (the rig in software, plant
``--disturbance`` as in the simulation) served on a pseudo-terminal, ``delta4 evaluate
--backend serial:PATH --controller residual --on-mcu --json`` against ``delta4 evaluate
--controller residual --json`` on the same plant (issue 18, item 6).

    python scripts/residual_on_mcu.py [--mcu python|c|thumb] [--controller residual]
        [--backend analytic] [--duration 10]

Prints both figures (tracking / sync RMSE, mean of joints / pairs, deg), their ratio, and the
authority each run reports.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys

from hil_timing import spawn_hil  # scripts/: the same start of delta4 hil


def evaluate(*args: str) -> dict:
    done = subprocess.run(
        [sys.executable, "-m", "delta4_env.cli.main", "evaluate", *args, "--json"],
        capture_output=True, text=True, check=False, timeout=600,
    )  # fmt: skip
    if done.returncode:
        raise SystemExit(f"delta4 evaluate {' '.join(args)}: {done.stderr.strip()}")
    return json.loads(done.stdout)


def mean(v: list[float]) -> float:
    return sum(v) / len(v)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mcu", default="c", choices=("python", "c", "thumb"))
    p.add_argument("--controller", default="residual")
    p.add_argument("--backend", default="analytic", help="the simulated plant of both runs")
    p.add_argument("--duration", default="10")
    p.add_argument("--disturbance", default="paper-rig", help="the plant's preset, both runs")
    args = p.parse_args()
    common = ["--controller", args.controller, "--duration", args.duration,
              "--disturbance", args.disturbance]  # fmt: skip
    sim = evaluate(*common, "--backend", args.backend)
    hil, port = spawn_hil(
        ["--mcu", args.mcu, "--backend", args.backend, "--disturbance", args.disturbance]
    )
    try:
        mcu = evaluate(*common, "--backend", f"serial:{port}", "--on-mcu")
    finally:
        hil.send_signal(signal.SIGINT)
        hil.wait(timeout=30)
    rows = []
    for name, r in (("simulation", sim), (f"on the MCU ({args.mcu})", mcu)):
        rows.append((name, mean(r["tracking_rmse_deg"]), mean(r["sync_rmse_deg"]),
                     r.get("authority")))  # fmt: skip
    for name, t, s, a in rows:
        print(f"{name}: tracking {t:.4f} deg, sync {s:.4f} deg, authority {a}")
    print(
        f"MCU / simulation: tracking {rows[1][1] / rows[0][1]:.3f}, "
        f"sync {rows[1][2] / rows[0][2]:.3f}"
    )


if __name__ == "__main__":
    main()
