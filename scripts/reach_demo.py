#!/usr/bin/env python
"""Delta4Reach-v1 with the paper's laws: do they reach the targets? (a figure and a table)

    python scripts/reach_demo.py [--seed 3] [--controllers ssmc,pid] [--out docs/reach.png]

Runs each controller over one Reach episode (3 random targets, 1 s minimum-jerk moves, 0.5 s
holds, 0.05 kg payload, paper-rig disturbances, PyBullet) and plots the platform's distance to
the current target and its theta error against time; prints the error at the end of each hold.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import baselines
import delta4_env  # noqa: F401  (registers the ids)
from delta4_env.app.figures import styles


def episode(controller: str, seed: int) -> dict[str, np.ndarray]:
    env = gym.make("delta4_env:Delta4Reach-v1")
    core = env.unwrapped
    policy = baselines.make(controller, dt=core.dt, description=core.description)
    obs, _ = env.reset(seed=seed)
    rows = []
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy.predict(obs)[0])
        done = terminated or truncated
        rows.append((info["t"], info["position_error_m"], info["theta_error_rad"]))
    segment = core.task.segment_steps
    env.close()
    a = np.array(rows)
    return {"t": a[:, 0], "mm": a[:, 1] * 1e3, "deg": np.degrees(a[:, 2]), "segment": segment}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=3)
    p.add_argument("--controllers", default="ssmc,pid")
    p.add_argument("--out", default="docs/reach.png")
    args = p.parse_args()
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    runs = {baselines.display_name(c): episode(c, args.seed) for c in names}
    print(f"Delta4Reach-v1, seed {args.seed}: error at the end of each hold (mm / deg)")
    for label, r in runs.items():
        ends = np.arange(r["segment"] - 1, len(r["t"]), r["segment"])
        cells = "  ".join(f"{r['mm'][i]:.3f} / {r['deg'][i]:+.3f}" for i in ends)
        print(f"  {label:6s} {cells}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    style = styles(list(runs))
    fig, axes = plt.subplots(2, 1, figsize=(8, 5), sharex=True, constrained_layout=True)
    for label, r in runs.items():
        axes[0].plot(r["t"], r["mm"], label=label, **style[label])
        axes[1].plot(r["t"], r["deg"], label=label, **style[label])
    for ax, ylabel, tol in (
        (axes[0], "|p - p*| (mm)", 2.0),
        (axes[1], "theta - theta* (deg)", 2.0),
    ):
        ax.axhline(tol, color="0.6", lw=0.8, ls="--")
        if ax is axes[1]:
            ax.axhline(-tol, color="0.6", lw=0.8, ls="--")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].set_yscale("log")
    axes[0].legend()
    axes[1].set_xlabel("time (s); a new target every 1.5 s (1 s move, 0.5 s hold)")
    fig.suptitle(f"Delta4Reach-v1: the paper's laws reach random targets (seed {args.seed})")
    fig.savefig(args.out, dpi=100)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
