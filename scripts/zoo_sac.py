"""SAC from scratch (no residual) through the RL Zoo with delta4's shipped file (issue 25).

``train`` runs the Zoo as a user would, on the bare id with ``--gym-packages delta4_env`` and
``--conf-file`` the shipped ``delta4_env/data/zoo/sac.yml``, under a wall-time budget (the
Zoo saves the model when it is interrupted); ``report`` reads the run's folder: the learning
curve (training episodes from the Zoo's monitor file, deterministic evaluations from
``evaluations.npz``) as a PNG and JSON, then one deterministic episode of the final model
(seed 0): its length, termination and tracking RMSE in degrees (the paper's eq 37, over every
control period).

    python scripts/zoo_sac.py train --minutes 18 --log /tmp/zoo         # needs rl_zoo3
    python scripts/zoo_sac.py report /tmp/zoo/sac/Delta4Track-Analytic-100Hz-v1_1 \\
        --png docs/zoo_sac_learning_curve.png --json docs/zoo_sac.json \\
        --also Delta4Track-PyBullet-100Hz-v1 Delta4Track-MuJoCo-100Hz-v1
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ENV_ID = "Delta4Track-Analytic-100Hz-v1"


def train(args: argparse.Namespace) -> int:
    from delta4_env import zoo

    cmd = [
        sys.executable,
        "-m",
        "rl_zoo3.train",
        "--algo",
        "sac",
        "--env",
        args.env,
        "--gym-packages",
        "delta4_env",
        "--conf-file",
        str(zoo.path("sac")),
        "--seed",
        str(args.seed),
        "-f",
        args.log,
        "--eval-freq",
        "5000",
        "--eval-episodes",
        "1",
        "--n-eval-envs",
        "1",
        "--num-threads",
        "1",
        "--device",
        "cpu",
    ]
    print(" ".join(cmd), flush=True)
    start = time.perf_counter()
    # SIGINT is ignored in a background job's children: restored, so the Zoo can catch it
    proc = subprocess.Popen(cmd, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        proc.wait(timeout=args.minutes * 60)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # the Zoo catches it and saves the model
        proc.wait()
    print(f"wall time {time.perf_counter() - start:.0f} s", flush=True)
    return 0


def learning_curve(folder: Path) -> dict:
    """Training episodes (monitor) and evaluations of a Zoo run's folder."""
    monitors = sorted(folder.glob("*.monitor.csv"))
    rows = np.loadtxt(monitors[0], delimiter=",", skiprows=2, ndmin=2) if monitors else None
    curve: dict = {"train": [], "eval": []}
    if rows is not None and len(rows):
        steps = np.cumsum(rows[:, 1])
        curve["train"] = [
            {"timesteps": int(s), "return": float(r), "length": int(n), "time_s": float(t)}
            for s, r, n, t in zip(steps, rows[:, 0], rows[:, 1], rows[:, 2], strict=True)
        ]
    evals = folder / "evaluations.npz"
    if evals.is_file():
        data = np.load(evals)
        curve["eval"] = [
            {"timesteps": int(t), "return": float(np.mean(r)), "length": int(np.mean(n))}
            for t, r, n in zip(data["timesteps"], data["results"], data["ep_lengths"], strict=True)
        ]
    return curve


def final_episode(folder: Path, env_id: str, model_id: str | None = None) -> dict:
    """One deterministic episode (seed 0) of the run's final model (trained on ``model_id``,
    default ``env_id``) on ``env_id``."""
    import gymnasium as gym
    from stable_baselines3 import SAC

    import delta4_env  # noqa: F401
    from delta4_env.evaluation import run_episode

    model_file = folder / f"{model_id or env_id}.zip"
    model = SAC.load(model_file, device="cpu")
    env = gym.make(env_id)
    try:
        result = run_episode(env, model, seed=0)
        return {
            "model": str(model_file),
            "agent_steps": env.unwrapped.episode_steps
            if not result.terminated
            else -(-result.steps // env.unwrapped.frame_skip),
            "control_periods": result.steps,
            "of_control_periods": env.unwrapped.reference.steps,
            "terminated": result.terminated,
            "termination_reason": result.termination_reason,
            "tracking_rmse_deg_mean": result.mean_tracking_deg,
            "tracking_rmse_deg": result.tracking_rmse_deg,
            "sync_rmse_deg_mean": result.mean_sync_deg,
        }
    finally:
        env.close()


def report(args: argparse.Namespace) -> int:
    folder = Path(args.folder)
    curve = learning_curve(folder)
    out = {"env_id": args.env, "curve": curve, "final": final_episode(folder, args.env)}
    train_rows = curve["train"]
    if train_rows:
        out["train_wall_s"] = train_rows[-1]["time_s"]
        out["train_timesteps"] = train_rows[-1]["timesteps"]
    out["also"] = [
        final_episode(folder, other, args.env) | {"env_id": other} for other in args.also
    ]
    final = out["final"]
    print(
        f"training: {out.get('train_timesteps')} agent steps, {len(train_rows)} episodes, "
        f"{out.get('train_wall_s', float('nan')):.0f} s (monitor's clock)"
    )
    for row in curve["eval"]:
        print(
            f"  eval at {row['timesteps']:>7}: return {row['return']:8.2f}, length {row['length']}"
        )
    print(
        f"final model, seed 0: {final['control_periods']}/{final['of_control_periods']} control "
        f"periods, terminated {final['terminated']} ({final['termination_reason']}), tracking "
        f"RMSE {final['tracking_rmse_deg_mean']:.3f} deg (joints "
        f"{', '.join(f'{v:.3f}' for v in final['tracking_rmse_deg'])})"
    )
    for row in out["also"]:
        print(
            f"final model on {row['env_id']}: {row['control_periods']}/"
            f"{row['of_control_periods']} control periods, terminated {row['terminated']}, "
            f"tracking RMSE {row['tracking_rmse_deg_mean']:.3f} deg"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(out) + "\n")  # one line: the curve is long
    if args.png and train_rows:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax_r, ax_n) = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)
        ts = [r["timesteps"] for r in train_rows]
        ax_r.plot(ts, [r["return"] for r in train_rows], ".", ms=2, alpha=0.4, label="training")
        ax_n.plot(ts, [r["length"] for r in train_rows], ".", ms=2, alpha=0.4, label="training")
        if curve["eval"]:
            te = [r["timesteps"] for r in curve["eval"]]
            ax_r.plot(te, [r["return"] for r in curve["eval"]], "o-", label="evaluation")
            ax_n.plot(te, [r["length"] for r in curve["eval"]], "o-", label="evaluation")
        ax_r.set_ylabel("episode return")
        ax_n.set_ylabel("episode length (agent steps)")
        ax_n.axhline(1000, color="k", lw=0.8, ls="--")
        ax_n.set_xlabel("agent steps (100 Hz)")
        ax_r.legend()
        ax_r.set_title(f"SAC from scratch, RL Zoo file, {args.env}")
        fig.tight_layout()
        fig.savefig(args.png, dpi=110)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train")
    t.add_argument("--env", default=ENV_ID)
    t.add_argument("--minutes", type=float, default=18.0)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--log", default=os.path.join("runs", "zoo"))
    r = sub.add_parser("report")
    r.add_argument("folder")
    r.add_argument("--env", default=ENV_ID)
    r.add_argument("--json")
    r.add_argument("--png")
    r.add_argument("--also", nargs="*", default=[], help="other ids to run the final model on")
    args = parser.parse_args(argv)
    return train(args) if args.command == "train" else report(args)


if __name__ == "__main__":
    sys.exit(main())
