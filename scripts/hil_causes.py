#!/usr/bin/env python
"""The causes of the old serial/simulation discrepancy (issue 20), one at a time.

Each figure is one episode of ``--controller`` on the circle, seed 0, ``paper-rig``, the
emulator in this process (pybullet, ``--mcu``); a cause's share is the ratio of the figures
with and without it (their product is the whole). The simulation side:

- ``sim``: ``delta4 evaluate``'s figure (true angles, the episode on the reference);
- ``+ encoders``: scored on the encoders, as a rig is (the sensor model's angles);
- ``+ lead-in``: starting where the serial backend's approach ends (at rest, then the lead-in);
- law on the host only: ``+ timing``: the protocol's one-period state delay (``timing
  serial``), and ``old instants``: that delayed state scored against the next period's
  reference (what the serial backend's RMSE did before it scored each state at its instant).

The hil side, law on the MCU (deterministic: the MCU's clock): ``start at rest`` (no lead-in:
the episode starts at rest on q_d(0)), ``last step polled`` (the episode's last state read from
a later poll, as before), and today's backend.

    python scripts/hil_causes.py --law mcu --duration 5
    python scripts/hil_causes.py --law host --duration 3
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

import baselines
from delta4_env import presets
from delta4_env.app.emulation import plant as plant_mod
from delta4_env.app.emulation.emulator import Emulator
from delta4_env.app.emulation.plant import emulated_config, emulated_sensors
from delta4_env.backends.serial import backend as backend_mod
from delta4_env.backends.serial import episode as episode_mod
from delta4_env.backends.serial.episode import EpisodeFrame
from delta4_env.backends.serial.onboard import on_mcu_policy
from delta4_env.cli.hil import make_emulator_backend, make_plant_spec
from delta4_env.env import Delta4TrackEnv
from delta4_env.evaluation import rmse
from delta4_env.trajectories import LEAD_IN


def figures(e: np.ndarray, eps: np.ndarray) -> tuple[float, float]:
    return float(np.degrees(rmse(e)).mean()), float(np.degrees(rmse(eps)).mean())


def roll(env: Delta4TrackEnv, policy: Any, measured: bool, old_instants: bool = False):
    """One episode; the RMSE means (deg) on the true or the measured angles, lead-in unscored."""
    obs, _ = env.reset(seed=0)
    ref = env.reference.q
    e_all, eps_all = [], []
    for k in range(env.reference.steps):
        obs, _, term, trunc, info = env.step(policy.predict(obs)[0])
        e = ref[info["scored_row"]] - info["measured_q"] if measured else info["tracking_error"]
        if old_instants:  # the state of t_k against q_d(t_{k+1})
            e = e + (ref[k + 1] - ref[k])
        e_all.append(e)
        eps_all.append(e - np.roll(e, -1))
        if term or trunc:
            break
    n = env.task.lead_steps
    return figures(np.array(e_all)[n:], np.array(eps_all)[n:])


def simulate(args: argparse.Namespace, **options: Any) -> tuple[float, float]:
    measured = options.pop("measured", False)
    old = options.pop("old_instants", False)
    options.setdefault("disturbance", args.plant)
    env = Delta4TrackEnv(duration=args.duration, **options)
    try:
        policy = baselines.make_from_spec(args.controller, env.dt, env.description, None)
        return roll(env, policy, measured, old)
    finally:
        env.close()


def on_hil(
    args: argparse.Namespace,
    lead_in: bool = True,
    last_polled: bool = False,
    phases_zero: bool = False,
):
    spec = make_plant_spec(args.plant)
    plant = spec.plant()
    emu = Emulator(
        make_emulator_backend("pybullet", plant, 1e-3),
        plant.description,
        config=emulated_config(plant.description, spec, 1e-3, 50),
        mcu=args.mcu,
        spec=spec,
    )
    emu.plant.begin_episode(EpisodeFrame(0))
    emu.start()
    saved = episode_mod.lead_in, backend_mod.SerialBackend.joint_state
    draws = plant_mod.episode_plant
    if phases_zero:  # as the hil of before: the preset's plant, its ripple phases all 0
        plant_mod.episode_plant = lambda template, dist, rng: template
    if not lead_in:
        episode_mod.lead_in = lambda *a, **k: (np.zeros((0, 4)),) * 3
    if last_polled:  # as before: after the reference's end, joint_state polls a later sample

        def old_joint_state(self: Any) -> tuple[np.ndarray, np.ndarray]:
            self._final = None
            return saved[1](self)

        backend_mod.SerialBackend.joint_state = old_joint_state
    try:
        env = Delta4TrackEnv(
            duration=args.duration, disturbance=args.plant, backend=f"serial:{emu.device}"
        )
        policy = baselines.make_from_spec(args.controller, env.dt, env.description, None)
        if args.law == "mcu":
            policy = on_mcu_policy(policy, env.backend)
        try:
            return roll(env, policy, measured=False)
        finally:
            env.close()
    finally:
        episode_mod.lead_in, backend_mod.SerialBackend.joint_state = saved
        plant_mod.episode_plant = draws
        emu.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--law", choices=("mcu", "host"), default="mcu")
    ap.add_argument("--mcu", default="c")
    ap.add_argument("--plant", default="paper-rig")
    ap.add_argument("--controller", default="ssmc")
    ap.add_argument("--duration", type=float, default=5.0)
    args = ap.parse_args()
    sensors = emulated_sensors(presets.preset(args.plant))
    rows: list[tuple[str, tuple[float, float]]] = []
    rows.append(("sim (delta4 evaluate)", simulate(args)))
    if args.law == "host":
        old = simulate(args, timing="serial", old_instants=True)
        rows.append(("+ timing serial", simulate(args, timing="serial")))
        base = {"timing": "serial"}
    else:
        base = {}
    rows.append(("+ encoders", simulate(args, measured=True, **base)))
    rows.append(
        (
            "+ lead-in (the sim it is held to)",
            simulate(args, measured=True, lead_in=LEAD_IN, **{**base, "disturbance": sensors}),
        )
    )
    if args.law == "mcu":
        rows.append(
            ("hil: as before (phases 0, at rest, last polled)", on_hil(args, False, True, True))
        )
        rows.append(("hil: start at rest, last step polled", on_hil(args, False, True)))
        rows.append(("hil: start at rest", on_hil(args, False, False)))
    rows.append(("hil (today)", on_hil(args)))
    prev = rows[0][1]
    first = prev
    for name, (t, s) in rows:
        print(
            f"{name:40s} {t:.5f} / {s:.5f}   step x{t / prev[0]:.4f} / x{s / prev[1]:.4f}"
            f"   vs sim x{t / first[0]:.4f} / x{s / first[1]:.4f}",
            flush=True,
        )
        prev = (t, s)
    if args.law == "host":
        t, s = old
        print(f"{'timing serial, old instants':40s} {t:.5f} / {s:.5f}   (the old scoring)")
    json.dump({"args": vars(args), "rows": rows}, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
