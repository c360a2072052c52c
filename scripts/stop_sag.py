#!/usr/bin/env python3
"""Sag and stop figures of issue 19's scenarios, on each MCU, from the emulated rig's tick log.

    scripts/stop_sag.py --mcu c --brake real --json
    scripts/stop_sag.py --mcu python --mcu c --mcu thumb --brake none --scenario stall_100ms_rest

Each row: the sag (deg from the pose at the trigger), the settle sag (deg after standstill from
the standstill pose), the time to standstill and to the end of the stop (s), the motor torque
when the brake gripped (N*m), the peak torque rate (N*m/s), whether a joint limit was reached,
how it ended (braked / powered hold / moving), the MCU's state and flags. The scenarios and the
rig: delta4_env/app/emulation/stop_cases.py and stop_scenarios.py (emulated time, no pty). The
same modules run on protocol version 3 (copy them into a checkout of main) for the v3 figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys

from delta4_env.app.emulation.stop_cases import SCENARIOS, run_scenario


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mcu", action="append", choices=("python", "c", "thumb"))
    p.add_argument("--brake", default="real", choices=("real", "none"))
    p.add_argument("--scenario", action="append", choices=tuple(SCENARIOS))
    p.add_argument("--json", action="store_true", help="one JSON list on stdout")
    args = p.parse_args(argv)
    rows = []
    for kind in args.mcu or ["python"]:
        for name in args.scenario or list(SCENARIOS):
            r = dataclasses.asdict(run_scenario(name, kind, args.brake))
            rows.append(
                {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
            )
    if args.json:
        print(json.dumps(rows))
        return 0
    print(
        f"{'scenario':24} {'mcu':6} {'sag':>8} {'settle':>7} {'still_s':>7} {'stop_s':>7} "
        f"{'tau_grip':>8} {'rate':>7} lim end / state / flags"
    )
    for r in rows:

        def f(x: object, spec: str) -> str:
            return format(x, spec) if isinstance(x, (int, float)) else "-"

        print(
            f"{r['scenario']:24} {r['mcu']:6} {f(r['sag_deg'], '8.3f')} "
            f"{f(r['settle_sag_deg'], '7.3f')} {f(r['standstill_s'], '7.3f')} "
            f"{f(r['stop_s'], '7.3f')} {f(r['tau_at_grip'], '8.3f')} {f(r['peak_rate'], '7.0f')} "
            f"{'Y' if r['limit_reached'] else 'n':3} {r['end']} / {r['state']} / {r['flags']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
