"""Returns of full torque, zero torque, PID and SSMC on Track and Reach (issue 25).

Each policy runs one default episode (seed 0) of ``Delta4Track-<Backend>-v1`` and
``Delta4Reach-<Backend>-v1`` (1 kHz, the registered defaults); the script prints its return,
length and termination, and checks the issue's rule: every policy that terminates early returns
less than every policy that survives (exit status 1 if not). docs/environment.md holds the
table this prints.

    python scripts/policy_returns.py                       # PyBullet and analytic
    python scripts/policy_returns.py --backends mujoco     # any registered backend infix
    python scripts/policy_returns.py --rate 100Hz          # the -100Hz- ids (frame_skip 10)
    python scripts/policy_returns.py --json returns.json   # also write the rows
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import gymnasium as gym
import numpy as np

import baselines
import delta4_env  # noqa: F401  (registers the ids)

TASKS = ("Delta4Track", "Delta4Reach")
POLICIES = ("ones", "zeros", "pid", "ssmc")
BACKENDS = {"pybullet": "PyBullet", "analytic": "Analytic", "mujoco": "MuJoCo"}


def run(env_id: str, policy: str, seed: int = 0) -> dict:
    """One episode of ``policy`` on ``env_id``: return, length, termination, wall time."""
    env = gym.make(env_id)
    try:
        if policy == "ones":
            act = lambda obs: np.ones(4, dtype=np.float32)  # noqa: E731
        elif policy == "zeros":
            act = lambda obs: np.zeros(4, dtype=np.float32)  # noqa: E731
        else:
            law = baselines.for_env(policy, env)
            act = lambda obs: law.predict(obs)[0]  # noqa: E731
        obs, _ = env.reset(seed=seed)
        total, steps, terminated, truncated, info = 0.0, 0, False, False, {}
        start = time.perf_counter()
        while not (terminated or truncated):
            obs, reward, terminated, truncated, info = env.step(act(obs))
            total += float(reward)
            steps += 1
        return {
            "env_id": env_id,
            "policy": policy,
            "return": total,
            "length": steps,
            "max_length": env.spec.max_episode_steps,
            "terminated": bool(terminated),
            "reason": info.get("termination_reason", "") if terminated else "",
            "wall_s": time.perf_counter() - start,
        }
    finally:
        env.close()


def check(rows: list[dict]) -> list[str]:
    """Per env id: every terminated policy's return below every surviving one's."""
    problems = []
    for env_id in dict.fromkeys(r["env_id"] for r in rows):
        mine = [r for r in rows if r["env_id"] == env_id]
        ended = [r for r in mine if r["terminated"]]
        alive = [r for r in mine if not r["terminated"]]
        if ended and alive:
            worst_alive = min(r["return"] for r in alive)
            best_ended = max(r["return"] for r in ended)
            if best_ended >= worst_alive:
                problems.append(
                    f"{env_id}: a terminated policy returns {best_ended:.2f} >= "
                    f"a surviving one's {worst_alive:.2f}"
                )
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", nargs="+", default=["pybullet", "analytic"])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--policies", nargs="+", default=list(POLICIES))
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rate", default="", choices=["", "100Hz"], help="agent rate infix")
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args(argv)
    rows = []
    print("| id | policy | return | length | terminated |")
    print("| --- | --- | ---: | ---: | --- |")
    for task in args.tasks:
        for backend in args.backends:
            env_id = "-".join(p for p in (task, BACKENDS[backend], args.rate, "v1") if p)
            for policy in args.policies:
                row = run(env_id, policy, args.seed)
                rows.append(row)
                ended = f"yes: {row['reason']}" if row["terminated"] else "no (truncated)"
                print(
                    f"| {env_id} | {policy} | {row['return']:.2f} | "
                    f"{row['length']}/{row['max_length']} | {ended} |",
                    flush=True,
                )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    problems = check(rows)
    for p in problems:
        print("FAIL:", p)
    if not problems:
        print(
            "OK: on every id, every policy that terminates early returns less than every "
            "policy that survives"
        )
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
