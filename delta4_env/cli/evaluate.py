"""``delta4 evaluate``: one controller (or agent) on one trajectory, the paper's RMSE metrics.

With ``--json`` stdout holds exactly one JSON object::

    {"controller", "trajectory", "backend", "duration_s", "steps", "tracking_rmse_deg": [4],
     "sync_rmse_deg": [4], "max_closure_error_mm", "terminated", "wall_s", ...}

(extra keys: "seed", "disturbance", "fault", "termination_reason").
"""

from __future__ import annotations

import argparse
import json
import sys

from delta4_env.cli.common import add_env_arguments, env_kwargs, make_policy
from delta4_env.evaluation import PAIRS


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score one controller on one trajectory (eq 37 RMSE)")
    p.add_argument(
        "--controller",
        default="ssmc",
        help="pid, spid, smc, ssmc (default), or a registered name such as residual[:PATH]",
    )
    add_env_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from delta4_env.env import Delta4TrackEnv
    from delta4_env.evaluation import run_episode

    env = Delta4TrackEnv(**env_kwargs(args))
    try:
        policy = make_policy(args.controller, env)
        result = run_episode(env, policy, seed=args.seed)
    finally:
        env.close()
    record = {
        "controller": args.controller,
        "trajectory": env.trajectory.name,
        "backend": args.backend,
        "duration_s": round(result.duration_s, 9),
        "steps": result.steps,
        "tracking_rmse_deg": result.tracking_rmse_deg,
        "sync_rmse_deg": result.sync_rmse_deg,
        "max_closure_error_mm": result.max_closure_error_mm,
        "terminated": result.terminated,
        "wall_s": round(result.wall_s, 3),
        "seed": args.seed,
        "disturbance": args.disturbance,
        "fault": args.fault,
        "termination_reason": result.termination_reason,
    }
    if args.json:
        json.dump(record, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(
        f"{args.controller} on {record['trajectory']} ({args.backend}, {args.disturbance}"
        f"{', fault ' + args.fault if args.fault else ''}): {result.steps} steps, "
        f"{result.duration_s:g} s simulated in {result.wall_s:.2f} s"
    )
    print(
        "tracking RMSE (deg)   "
        + "  ".join(f"J{j + 1} {v:.4f}" for j, v in enumerate(result.tracking_rmse_deg))
    )
    print(
        "sync RMSE (deg)       "
        + "  ".join(f"{p} {v:.4f}" for p, v in zip(PAIRS, result.sync_rmse_deg, strict=True))
    )
    closure = result.max_closure_error_mm
    print(f"max loop-closure error: {'n/a' if closure is None else f'{closure:.4f} mm'}")
    if result.terminated:
        print(f"terminated early: {result.termination_reason}")
    return 0
