#!/usr/bin/env python3
"""Sag and stop figures of issue 19's scenarios, on each MCU, from the emulated rig's tick log.

    scripts/stop_sag.py --mcu c --brake real --json
    scripts/stop_sag.py --mcu python --mcu c --mcu thumb --brake none --scenario stall_100ms_rest
    scripts/stop_sag.py --mcu python --mcu c --mcu thumb --brake real --brake none \\
        --v3 a62e50b --markdown docs/stop-sag.md

Each row: the sag (deg from the pose at the trigger), the settle sag (deg after standstill from
the standstill pose), the time to standstill and to the end of the stop (s), the motor torque
when the brake gripped (N*m), the peak torque rate (N*m/s), whether a joint limit was reached,
how it ended (braked / powered hold / moving), the MCU's state and flags. The scenarios and the
rig: delta4_env/app/emulation/stop_cases.py and stop_scenarios.py (emulated time, no pty).

``--v3 REF`` also plays every scenario on protocol version 3: the git revision REF (a commit of
main before issue 19) is exported to a temporary directory, the three scenario modules
(stop_cases.py, stop_scenarios.py, brake.py) are copied into it, and this script runs there in a
subprocess. ``--markdown FILE`` writes the v3/v4 table and the goal check of each row.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from delta4_env.app.emulation.stop_cases import SCENARIOS, goal, run_scenario
from delta4_env.backends.serial import protocol as proto

ROOT = Path(__file__).resolve().parents[1]
MODULES = ("stop_cases.py", "stop_scenarios.py", "brake.py")


def run_rows(mcus: list[str], brakes: list[str], scenarios: list[str]) -> list[dict]:
    rows = []
    for brake in brakes:
        for kind in mcus:
            for name in scenarios:
                r = dataclasses.asdict(run_scenario(name, kind, brake))
                rows.append(
                    {
                        k: (None if isinstance(v, float) and math.isnan(v) else v)
                        for k, v in r.items()
                    }
                )
    return rows


def run_v3(ref: str, mcus: list[str], brakes: list[str], scenarios: list[str]) -> list[dict]:
    """The same scenarios on protocol version 3: REF exported, the modules copied, run there."""
    tmp = Path(tempfile.mkdtemp(prefix="stop-sag-v3-"))
    try:
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", ref], check=True, capture_output=True
        ).stdout
        subprocess.run(["tar", "-x", "-C", str(tmp)], input=archive, check=True)
        dst = tmp / "delta4_env" / "app" / "emulation"
        for m in MODULES:
            shutil.copy(ROOT / "delta4_env" / "app" / "emulation" / m, dst / m)
        shutil.copy(Path(__file__), tmp / "stop_sag.py")
        cmd = [sys.executable, str(tmp / "stop_sag.py"), "--json"]
        for k in mcus:
            cmd += ["--mcu", k]
        for b in brakes:
            cmd += ["--brake", b]
        for s in scenarios:
            cmd += ["--scenario", s]
        env = dict(os.environ, PYTHONPATH=str(tmp))
        out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env, cwd=tmp)
        rows = json.loads(out.stdout)
        if any(r["version"] != 3 for r in rows):
            raise SystemExit(f"--v3 {ref}: that revision does not speak protocol version 3")
        return rows
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _f(x: object, spec: str) -> str:
    return format(x, spec) if isinstance(x, (int, float)) and not isinstance(x, bool) else "-"


def markdown(v4: list[dict], v3: list[dict] | None, command: str) -> str:
    old = {(r["scenario"], r["mcu"], r["brake"]): r for r in v3 or []}
    lines = [
        "# Stops of a gravity-loaded arm: protocol v3 against v4 (issue 19)",
        "",
        "Written by `scripts/stop_sag.py`; do not edit by hand. Regenerate with",
        "",
        f"    {command}",
        "",
        "The rig: each MCU (python, c, thumb) on one emulated 1 ms clock with the analytic",
        "plant (gravity 0.69 N*m per joint at the home pose, no friction: the worst case) and the",
        "holding brake of `delta4 hil --brake` (real: 1.3 N*m static, 30 ms release, 20 ms",
        "engage, 0.1 deg backlash; none: no brake). The scenarios:",
        "`delta4_env/app/emulation/stop_cases.py`.",
        "The watchdog is 5 periods (5 ms): a host stall of 10 ms already trips it.",
        "",
        "Columns: **sag** = largest joint deviation (deg) from the pose at the trigger;",
        "**settle** = largest deviation (deg) after standstill from the standstill pose (for a",
        "trigger while moving, this is the sag; the `sag` column is then the braking distance);",
        "**still** = trigger to standstill (s); **stop** = trigger to the end of the stop (servo",
        "off, or the powered hold in v4) (s); **tau grip** = motor torque when the brake gripped",
        "(N*m); **rate** = peak torque change per period after the trigger (N*m/s); **lim** =",
        "a joint limit reached; **end** = how it ended. In v3 the brake follows servo-on (the",
        "drive's MBR output).",
        "",
        "Goals (v4): `--brake real`: braked at standstill, sag <= 0.2 deg; `--brake none`, or a",
        "brake that cannot hold: powered hold, sag <= 0.5 deg; no joint limit in any test.",
        "",
    ]
    met = total = 0
    for brake in dict.fromkeys(r["brake"] for r in v4):
        lines += [
            f"## --brake {brake}",
            "",
            "| scenario | mcu | v3 sag | v3 settle | v3 lim | v3 end | v4 sag | v4 settle | "
            "v4 still | v4 stop | v4 tau grip | v4 rate | v4 lim | v4 end / state / flags | "
            "goal | met |",
            "|---|---|---:|---:|---|---|---:|---:|---:|---:|---:|---:|---|---|---|---|",
        ]
        for r in (r for r in v4 if r["brake"] == brake):
            o = old.get((r["scenario"], r["mcu"], r["brake"]))
            g, ok = goal(r)
            if r["end"] != "n/a":
                total += 1
                met += ok
            v3cells = (
                [
                    _f(o["sag_deg"], ".3f"),
                    _f(o["settle_sag_deg"], ".3f"),
                    "Y" if o["limit_reached"] else "n",
                    o["end"],
                ]
                if o
                else ["-"] * 4
            )
            lines.append(
                "| "
                + " | ".join(
                    [
                        r["scenario"],
                        r["mcu"],
                        *v3cells,
                        _f(r["sag_deg"], ".3f"),
                        _f(r["settle_sag_deg"], ".3f"),
                        _f(r["standstill_s"], ".3f"),
                        _f(r["stop_s"], ".3f"),
                        _f(r["tau_at_grip"], ".3f"),
                        _f(r["peak_rate"], ".0f"),
                        "Y" if r["limit_reached"] else "n",
                        f"{r['end']} / {r['state']} / {r['flags'].replace('|', '+')}",
                        g,
                        "yes" if ok else "**NO**",
                    ]
                )
                + " |"
            )
        lines.append("")
    v3lim = sum(1 for r in v3 or [] if r["limit_reached"])
    lines += [
        "## Summary",
        "",
        f"- v4: {met} of {total} rows meet their goal; "
        f"{sum(1 for r in v4 if r['limit_reached'])} reach a joint limit.",
    ]
    if v3:
        lines.append(f"- v3: {v3lim} of {len(v3)} rows reach a joint limit.")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--mcu", action="append", choices=("python", "c", "thumb"))
    p.add_argument("--brake", action="append", choices=("real", "none"))
    p.add_argument("--scenario", action="append", choices=tuple(SCENARIOS))
    p.add_argument("--json", action="store_true", help="one JSON list on stdout")
    p.add_argument("--v3", metavar="REF", help="also run on protocol v3 at git revision REF")
    p.add_argument("--markdown", metavar="FILE", help="write the v3/v4 table to FILE")
    args = p.parse_args(argv)
    mcus = args.mcu or ["python"]
    brakes = args.brake or ["real"]
    scenarios = args.scenario or list(SCENARIOS)
    rows = run_rows(mcus, brakes, scenarios)
    if args.json:
        print(json.dumps(rows))
        return 0
    if args.markdown:
        if proto.PROTOCOL_VERSION < 4:
            raise SystemExit("--markdown compares v3 with v4: run it on protocol version 4")
        v3 = run_v3(args.v3, mcus, brakes, scenarios) if args.v3 else None
        command = "scripts/stop_sag.py " + " ".join(
            [f"--mcu {k}" for k in mcus]
            + [f"--brake {b}" for b in brakes]
            + [f"--scenario {s}" for s in args.scenario or []]
            + ([f"--v3 {args.v3}"] if args.v3 else [])
            + [f"--markdown {args.markdown}"]
        )
        Path(args.markdown).write_text(markdown(rows, v3, command))
    print(
        f"{'scenario':24} {'mcu':6} {'brake':5} {'sag':>8} {'settle':>7} {'still_s':>7} "
        f"{'stop_s':>7} {'tau_grip':>8} {'rate':>7} lim end / state / flags"
    )
    for r in rows:
        print(
            f"{r['scenario']:24} {r['mcu']:6} {r['brake']:5} {_f(r['sag_deg'], '8.3f')} "
            f"{_f(r['settle_sag_deg'], '7.3f')} {_f(r['standstill_s'], '7.3f')} "
            f"{_f(r['stop_s'], '7.3f')} {_f(r['tau_at_grip'], '8.3f')} "
            f"{_f(r['peak_rate'], '7.0f')} "
            f"{'Y' if r['limit_reached'] else 'n':3} {r['end']} / {r['state']} / {r['flags']}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
