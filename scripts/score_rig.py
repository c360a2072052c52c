"""The paper's 32 numbers (Tables 2-3) against a disturbance preset or a rig file.

    python scripts/score_rig.py PRESET_OR_RIG_TOML [--backend pybullet] [--seeds 5]

Prints sim/paper per number for PID and SMC (the rows ``delta4 calibrate`` fits by default)
and SPID and SSMC (held out), their median, worst factor, count within 1.5x and mean squared
log ratio, and the fraction of steps with a joint at the 8 V full scale (docs/rig-model.md).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from delta4_env.app.calibration import objective as cal
from delta4_env.app.calibration import targets as tg


def _line(label: str, ratios: list[float]) -> str:
    r = np.asarray(ratios)
    factor = np.maximum(r, 1 / r)
    return (
        f"{label}: median {np.median(r):.3f}, worst {factor.max():.2f}x, "
        f"{int(np.sum(factor <= 1.5))}/{r.size} within 1.5x, mean squared log "
        f"{np.mean(np.log(r) ** 2):.4f}"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("preset", help="a preset name or a rig file (preset.toml)")
    ap.add_argument("--backend", default="pybullet")
    ap.add_argument("--seeds", type=int, default=5)
    args = ap.parse_args()
    rig = cal.PresetRig(args.preset)
    t0 = time.perf_counter()
    sim = cal.simulate(rig, tg.PAPER_CONTROLLERS, list(range(args.seeds)), args.backend)
    rows = {
        "PID, SMC": tg.fitted_rows(("pid", "smc")),
        "SPID, SSMC": tg.held_out_rows(("pid", "smc")),
    }
    every: list[float] = []
    for label, target in rows.items():
        r = cal.ratios(sim, target)
        for c, row in r.items():
            t = " ".join(f"{x:.2f}" for x in row["tracking"])
            s = " ".join(f"{x:.2f}" for x in row["sync"])
            print(f"{c.upper():5s} tracking {t}   sync {s}")
        print(_line(label, cal.flat(r)))
        every += cal.flat(r)
    print(_line("all 32", every))
    sat = ", ".join(f"{c.upper()} {sim[c]['saturated_fraction']:.2f}" for c in sim)
    print(f"steps at the 8 V full scale: {sat}; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
