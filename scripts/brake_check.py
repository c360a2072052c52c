#!/usr/bin/env python3
"""The payload for the brake holding check of docs/hardware-bringup.md step 9a.

    scripts/brake_check.py                      # the mass at the home pose for 1.2 x 0.84 N*m
    scripts/brake_check.py --factor 1.2 --write-description /tmp/brake-test.toml

Each joint's brake must hold 1.2 x the peak gravity torque of the workspace (0.84 N*m on the
paper's circle). With the drives off and the brakes engaged, a payload hung at the platform
centre loads every joint at the home pose (the four joints alike) with the model's gravity
torque; this prints the payload (kg) for which that torque is ``--factor`` x ``--peak``.
``--write-description FILE`` writes the shipped robot.toml with that payload, so that
``delta4 hil --backend analytic --description FILE`` rehearses the check
(``DELTA4_RIG_BRAKE_LOAD=1 pytest -m hardware tests/hardware -k brake_holds``).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
from pathlib import Path

import numpy as np

from delta4_env import description, kinematics
from delta4_env.backends.analytic.model import gravity_torque

PEAK = 0.84  # N*m: the peak gravity torque per joint on the paper's circle (docs/protocol.md 1)


def joint_load(desc: description.RobotDescription, payload: float) -> float:
    """The largest |gravity torque| of a joint at the home pose with ``payload`` kg (N*m)."""
    d = dataclasses.replace(desc, payload_mass=payload)
    q = kinematics.inverse(d, np.asarray(d.home_pose, dtype=float))
    return float(np.max(np.abs(gravity_torque(d, q))))


def payload_for(desc: description.RobotDescription, load: float) -> float:
    """The payload (kg) for which each joint carries ``load`` N*m at the home pose."""
    lo, hi = 0.0, 1.0
    if joint_load(desc, lo) >= load:
        return 0.0
    while joint_load(desc, hi) < load:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if joint_load(desc, mid) < load else (lo, mid)
    return hi


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--factor", type=float, default=1.2)
    p.add_argument("--peak", type=float, default=PEAK, help="N*m (default 0.84)")
    p.add_argument("--write-description", metavar="FILE", type=Path)
    args = p.parse_args(argv)
    desc = description.load()
    load = args.factor * args.peak
    m = payload_for(desc, load)
    print(
        f"home pose: {joint_load(desc, 0.0):.3f} N*m per joint without payload; "
        f"{load:.3f} N*m ({args.factor} x {args.peak}) with {m:.3f} kg at the platform centre "
        f"(check: {joint_load(desc, m):.3f} N*m)"
    )
    if args.write_description:
        src = (Path(description.__file__).parent / "data" / "robot.toml").read_text()
        out, n = re.subn(r"(?m)^payload_mass = [^#\n]*", f"payload_mass = {m:.4f}     ", src)
        if n != 1:
            raise SystemExit("robot.toml: no payload_mass line to replace")
        args.write_description.write_text(out)
        print(f"wrote {args.write_description}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
