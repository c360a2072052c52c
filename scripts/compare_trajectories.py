#!/usr/bin/env python
"""The four controllers (plus registered extras) on every built-in trajectory, and under faults.

Prints mean tracking / mean synchronization RMSE (deg) per controller and scenario, and whether
the synchronous laws keep their advantage (SPID vs PID, SSMC vs SMC). ``--json`` for scripts.

    python scripts/compare_trajectories.py [--disturbance paper-rig] [--faults 2:0.8@2 3:0.8@5]
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from delta4_env.app import benchmark as bench
from delta4_env.cli.benchmark import EXTRA_ROWS
from delta4_env.cli.common import controller_names
from delta4_env.trajectories import BUILTINS


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--disturbance", default="paper-rig")
    p.add_argument("--faults", nargs="*", default=["2:0.8@2", "4:0.8@1"])
    p.add_argument("--extras", action="store_true", help="add SSMC+RL / CTC rows if registered")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    rows = list(bench.PAPER_CONTROLLERS)
    if args.extras:
        rows += [(label, name) for label, name in EXTRA_ROWS if name in controller_names()]
    tasks = []
    for traj in BUILTINS:
        env = {"trajectory": traj, "disturbance": args.disturbance}
        tasks += [bench.Task(traj, label, spec, env, 0) for label, spec in rows]
    for fault in args.faults:
        env = {"trajectory": "circle", "disturbance": args.disturbance, "fault": fault}
        tasks += [bench.Task(f"circle, fault {fault}", label, spec, env, 0) for label, spec in rows]
    results = bench.execute(tasks)
    table = {}
    for scenario in [t.scenario for t in tasks if t.label == rows[0][0]]:
        agg = bench.aggregate(results, scenario)
        table[scenario] = {
            label: {
                "tracking": float(np.mean(r.tracking)),
                "sync": float(np.mean(r.sync)),
                "terminated": bool(r.terminated),
            }
            for label, r in agg.items()
        }
    if args.json:
        json.dump(table, sys.stdout, indent=1)
        print()
        return 0
    labels = [label for label, _ in rows]
    print(f"mean tracking / mean sync RMSE (deg), disturbance {args.disturbance}, seed 0")
    print(f"{'scenario':26s}" + "".join(f"{lab:>18s}" for lab in labels) + "   sync advantage")
    for scenario, cells in table.items():
        line = "".join(
            f"{cells[lab]['tracking']:>9.4f} / {cells[lab]['sync']:.4f}" for lab in labels
        )
        ok = (
            cells["SPID"]["sync"] < cells["PID"]["sync"]
            and cells["SSMC"]["sync"] < cells["SMC"]["sync"]
        )
        track_ok = (
            cells["SPID"]["tracking"] <= cells["PID"]["tracking"]
            and cells["SSMC"]["tracking"] <= cells["SMC"]["tracking"]
        )
        print(
            f"{scenario:26s}{line}   sync {'yes' if ok else 'NO'}, tracking "
            f"{'yes' if track_ok else 'no'}"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
