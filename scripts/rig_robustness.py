"""The four laws clean, under ``--fault 3:0.5@2`` and with ``--payload 0.1`` (docs/rig-model.md 4).

    python scripts/rig_robustness.py [PRESET ...]   (default: paper-rig paper-rig-calibrated)

PyBullet, seeds 0-2, one circle period; mean tracking / sync RMSE (deg) and the fraction of
steps with a joint at the 8 V full scale.
"""

from __future__ import annotations

import sys

import numpy as np

from delta4_env import disturbances, presets
from delta4_env.app.episodes import single as episodes
from delta4_env.env import Delta4TrackEnv

CONTROLLERS = ("pid", "spid", "smc", "ssmc")
SEEDS = (0, 1, 2)


def conditions(base: disturbances.Disturbances) -> dict[str, disturbances.Disturbances]:
    return {
        "clean": base,
        "fault 3:0.5@2": base.with_fault("3:0.5@2"),
        "payload +0.1 kg": base.with_payload(0.1),
    }


def main(names: list[str]) -> None:
    for name in names or ["paper-rig", "paper-rig-calibrated"]:
        for cond, dist in conditions(presets.preset(name)).items():
            env = Delta4TrackEnv(disturbance=dist)
            try:
                for c in CONTROLLERS:
                    policy = episodes.make_policy(c, env.dt, env.description)
                    rows = [episodes.run_policy(env, policy, s) for s in SEEDS]
                    tr, sy, sat = (
                        float(np.mean([r[k] for r in rows]))
                        for k in ("tracking_rmse_deg", "sync_rmse_deg", "saturated_fraction")
                    )
                    print(f"{name:22s} {cond:16s} {c.upper():5s} {tr:.4f} / {sy:.4f} ({sat:.2f})")
            finally:
                env.close()


if __name__ == "__main__":
    main(sys.argv[1:])
