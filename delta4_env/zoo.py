"""The RL Zoo's hyperparameter files shipped with delta4 (``delta4_env/data/zoo/ALGO.yml``).

``python -m delta4_env.zoo sac`` prints the path of the SAC file, for the Zoo's
``--conf-file`` (docs/environment.md, "Training"); :func:`hyperparameters` reads one id's
entry as the Zoo does, and :func:`sb3_kwargs` turns it into stable-baselines3 keyword
arguments (the Zoo's own keys, ``n_timesteps`` and the like, removed; ``policy_kwargs``
evaluated from its string).
"""

from __future__ import annotations

import sys
from importlib import resources
from pathlib import Path
from typing import Any

import yaml

#: Keys of a Zoo entry that are the Zoo's, not the algorithm's.
ZOO_KEYS = frozenset(
    {
        "n_timesteps",
        "n_envs",
        "normalize",
        "env_wrapper",
        "vec_env_wrapper",
        "callback",
        "frame_stack",
        "env_kwargs",
        "eval_env_kwargs",
        "normalize_kwargs",
    }
)


def path(algo: str = "sac") -> Path:
    """The shipped Zoo file of ``algo`` (FileNotFoundError naming the ones there are)."""
    folder = resources.files("delta4_env") / "data" / "zoo"
    file = Path(str(folder / f"{algo}.yml"))
    if not file.is_file():
        shipped = sorted(p.stem for p in Path(str(folder)).glob("*.yml"))
        raise FileNotFoundError(f"no RL Zoo file for {algo!r}: delta4 ships {shipped}")
    return file


def hyperparameters(env_id: str, algo: str = "sac") -> dict[str, Any]:
    """The entry of ``env_id`` in the Zoo file of ``algo`` (KeyError if it has none)."""
    with open(path(algo)) as fh:
        table = yaml.safe_load(fh)
    if env_id not in table:
        raise KeyError(f"{path(algo).name} has no entry for {env_id!r}: it has {sorted(table)}")
    return dict(table[env_id])


def sb3_kwargs(env_id: str, algo: str = "sac") -> dict[str, Any]:
    """The entry of ``env_id`` as keyword arguments of the stable-baselines3 algorithm."""
    params = {k: v for k, v in hyperparameters(env_id, algo).items() if k not in ZOO_KEYS}
    if isinstance(params.get("policy_kwargs"), str):  # the Zoo evaluates it the same way
        params["policy_kwargs"] = eval(params["policy_kwargs"], {"dict": dict})
    return params


if __name__ == "__main__":
    print(path(sys.argv[1] if len(sys.argv) > 1 else "sac"))
