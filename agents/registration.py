"""``residual`` (SSMC + the shipped RL residual), registered as an entry point of the group
``delta4.controllers``.

``baselines.make("residual", dt=..., description=...)`` loads ``agents/data/residual_ssmc.zip``;
``path=...`` (``delta4 evaluate --controller residual:PATH``) loads another model. Importing
this module is cheap: torch and stable-baselines3 are imported when a model is loaded.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from agents.config import DATA_DIR
from agents.residual_policy import ResidualPolicy
from delta4_env.description import RobotDescription

NAME = "residual"
DEFAULT_MODEL: Path = DATA_DIR / "residual_ssmc.zip"


def residual(
    dt: float = 1e-3,
    description: RobotDescription | None = None,
    path: str | Path | None = None,
    **overrides: Any,
) -> ResidualPolicy:
    """The residual controller of the model at ``path`` (default: the shipped one)."""
    return ResidualPolicy.load(path or DEFAULT_MODEL, dt=dt, description=description, **overrides)


residual.display_name = "SSMC+RL"  # type: ignore[attr-defined]
