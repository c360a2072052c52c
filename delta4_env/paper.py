"""The paper's Tables 2 and 3 (degrees), shipped as package data."""

from __future__ import annotations

import tomllib
from functools import cache
from importlib import resources


@cache
def tables() -> dict[str, dict[str, list[float]]]:
    """``{"PID": {"tracking_rmse": [4], "sync_rmse": [4]}, ...}`` for PID, SPID, SMC, SSMC."""
    text = resources.files("delta4_env.data").joinpath("paper_tables.toml").read_text()
    return {k: {m: list(v) for m, v in d.items()} for k, d in tomllib.loads(text).items()}
