"""Time of a copy of a delta4 env at control step 9,000 of the circle (issue 25).

Runs SSMC on ``Delta4Env("track", backend=B)`` (1 kHz, the default episode, seed 0) for
``--step`` steps, then times ``copy.deepcopy(env)`` and a ``pickle`` round trip (median of
``--repeat``), and checks that the copy steps on exactly as the original does (200 steps).

It uses only what every version of delta4 since the copy protocol has (``Delta4Env``,
``baselines.make``), so the same script measures an older commit too:

    python scripts/copy_time.py                                   # this tree
    git worktree add /tmp/h25-before 5d0ef88
    PYTHONPATH=/tmp/h25-before python scripts/copy_time.py        # before (replays the episode)
"""

from __future__ import annotations

import argparse
import copy
import json
import pickle
import statistics
import sys
import time

import numpy as np

import baselines
import delta4_env
from delta4_env.env import Delta4Env


def measure(backend: str, step: int, repeat: int) -> dict:
    env = Delta4Env("track", backend=backend)
    law = baselines.make("ssmc", dt=env.dt, description=env.description)
    obs, _ = env.reset(seed=0)
    for _ in range(step):
        obs, _, terminated, truncated, _ = env.step(law.predict(obs)[0])
        assert not (terminated or truncated), f"episode ended before step {step}"
    deep, pick = [], []
    for _ in range(repeat):
        start = time.perf_counter()
        twin = copy.deepcopy(env)
        deep.append(time.perf_counter() - start)
        twin.close()
        start = time.perf_counter()
        twin = pickle.loads(pickle.dumps(env))
        pick.append(time.perf_counter() - start)
        twin.close()
    twin = copy.deepcopy(env)
    same = True
    for _ in range(200):  # the copy's next 200 steps, under the same actions
        action = law.predict(obs)[0]
        obs = env.step(action)[0]
        same = same and bool(np.array_equal(obs, twin.step(action)[0]))
    twin.close()
    env.close()
    return {
        "backend": backend,
        "step": step,
        "deepcopy_s": statistics.median(deep),
        "pickle_round_trip_s": statistics.median(pick),
        "copy_steps_on_identically": same,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", nargs="+", default=["pybullet", "analytic", "mujoco"])
    parser.add_argument("--step", type=int, default=9000)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--json", help="write the rows to this file")
    args = parser.parse_args(argv)
    print(f"delta4_env from {delta4_env.__file__}")
    rows = []
    for backend in args.backends:
        try:
            row = measure(backend, args.step, args.repeat)
        except (ImportError, ValueError) as exc:  # e.g. mujoco not installed
            print(f"{backend}: not measured ({exc})")
            continue
        rows.append(row)
        print(
            f"{backend}: deepcopy at step {row['step']}: {row['deepcopy_s'] * 1e3:.1f} ms, "
            f"pickle round trip {row['pickle_round_trip_s'] * 1e3:.1f} ms, "
            f"next 200 steps identical: {row['copy_steps_on_identically']}",
            flush=True,
        )
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
