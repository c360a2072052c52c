"""A run directory: its evaluation CSV, checkpoints, resume checks and saved models."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path
from typing import Any

from agents import features as feat
from agents.config import ConfigError, TrainConfig
from agents.residual_policy import FORMAT, metadata_path

CSV_FIELDS = (
    "timesteps",
    "inner_steps",
    "wall_s",
    "eval_wall_s",
    "tracking_rmse_deg",
    "sync_rmse_deg",
    "tracking_j1",
    "tracking_j2",
    "tracking_j3",
    "tracking_j4",
    "sync_12",
    "sync_23",
    "sync_34",
    "sync_41",
    "terminated",
)
OFF_POLICY = ("sac", "td3")
CHECKPOINT_RE = re.compile(r"^model_(\d+)_steps\.zip$")


def _prune_checkpoints(folder: Path, keep: int) -> None:
    found = sorted(int(m.group(1)) for p in folder.iterdir() if (m := CHECKPOINT_RE.match(p.name)))
    for steps in found[:-keep]:
        (folder / f"model_{steps}_steps.zip").unlink(missing_ok=True)
        (folder / f"model_replay_buffer_{steps}_steps.pkl").unlink(missing_ok=True)


def _append_csv(path: Path, row: dict[str, Any]) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=CSV_FIELDS)
        if new:
            w.writeheader()
        w.writerow(row)


def read_csv(path: Path) -> list[dict[str, float]]:
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(fh)]


def _csv_steps(path: Path) -> list[int]:
    return [int(r["timesteps"]) for r in read_csv(path)]


# ---- checkpoints and resume ---------------------------------------------------------------------
def latest_checkpoint(out: Path) -> tuple[Path, Path | None] | None:
    """(model zip, replay buffer or None) of the checkpoint with the most steps in ``out``."""
    folder = out / "checkpoints"
    if not folder.is_dir():
        return None
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := CHECKPOINT_RE.match(p.name))]
    if not found:
        return None
    steps, path = max(found)
    buffer = folder / f"model_replay_buffer_{steps}_steps.pkl"
    return path, buffer if buffer.exists() else None


def _check_resume(config: TrainConfig, out: Path) -> TrainConfig:
    saved_path = out / "config.json"
    if not saved_path.exists():
        raise ConfigError(f"--resume: {saved_path} not found (no run to continue in {out})")
    saved = TrainConfig.from_json(json.loads(saved_path.read_text()))
    for name in (
        "algo",
        "base",
        "alpha",
        "rate_divider",
        "seed",
        "backend",
        "disturbance",
        "trajectory",
        "description",
        "duration",
        "random_trajectories",
        "random_pool",
        "features",
        "critic_features",
    ):
        if getattr(saved, name) != getattr(config, name):
            raise ConfigError(
                f"--resume: {name} = {getattr(config, name)!r} differs from the run in {out} "
                f"({getattr(saved, name)!r})"
            )
    return config


def model_metadata(config: TrainConfig, model: Any, wall_s: float) -> dict[str, Any]:
    return {
        "format": FORMAT,
        "algo": config.algo,
        "base": config.base,
        "alpha": config.alpha,
        "rate_divider": config.rate_divider,
        "features": feat.VERSION,
        "feature_groups": list(config.features),
        "critic_feature_groups": config.observation_groups(),
        "control_hz": 1000.0,
        "seed": config.seed,
        "steps": int(model.num_timesteps),
        "inner_steps": int(model.num_timesteps) * config.rate_divider,
        "n_envs": int(model.n_envs),
        "backend": config.backend,
        "disturbance": config.disturbance,
        "trajectory": config.trajectory,
        "description": config.description,
        "random_trajectories": config.random_trajectories,
        "net_arch": (config.hyperparameters.get("policy_kwargs") or {}).get("net_arch"),
        "train_wall_s": round(wall_s, 1),
        "command": config.command,
    }


def save_model(model: Any, path: Path, metadata: dict[str, Any]) -> Path:
    """``path`` (SB3 zip, no replay buffer) and its metadata JSON next to it."""
    model.save(str(path))
    metadata_path(path).write_text(json.dumps(metadata, indent=2) + "\n")
    return path


def _save_checkpoint(model: Any, out: Path, config: TrainConfig) -> None:
    folder = out / "checkpoints"
    folder.mkdir(parents=True, exist_ok=True)
    n = int(model.num_timesteps)
    model.save(str(folder / f"model_{n}_steps.zip"))
    if config.algo in OFF_POLICY:
        model.save_replay_buffer(str(folder / f"model_replay_buffer_{n}_steps.pkl"))
