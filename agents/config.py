"""Training configuration of the residual agents: defaults, the per-algorithm YAML files.

Hyperparameters live in ``agents/data/<algo>.yaml`` (one file per algorithm, SB3 keyword
arguments plus a few keys of ours, see :data:`OWN_KEYS`). Everything a run needs is in one
:class:`TrainConfig`, written to ``DIR/config.json`` so that ``--resume`` can check it continues
the same run.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import yaml

DATA_DIR = Path(__file__).resolve().parent / "data"
ALGOS: tuple[str, ...] = ("sac", "td3", "ppo")

#: Residual authority: applied = clip(base + ALPHA * residual, -1, 1), residual in [-1, 1]^4.
#: 0.3 of the peak torque (1.14 N*m) covers the ~0.19 static gravity/friction load the SSMC
#: leaves to its loop stiffness with room for the ripple; see docs/residual-rl.md.
DEFAULT_ALPHA = 0.3
#: Residual held for this many 1 kHz steps (100 Hz): measured in docs/residual-rl.md.
DEFAULT_RATE_DIVIDER = 10

#: Keys of the YAML files that are ours, not SB3's.
OWN_KEYS = (
    "horizon_s",  # discount horizon in seconds: gamma = exp(-agent_dt / horizon_s)
    "tracking_weight",  # env reward weight of |e|^2 (deg^2) in training (default 1)
    "sync_weight",  # env reward weight of |eps|^2 (deg^2) in training (default 1)
    "reward_scale",  # training reward = reward_scale * mean inner-step env reward (deg^2)
    "reward_clip",  # ... clipped below at -reward_clip
    "residual_rate_weight",  # training cost of |r_t - r_(t-1)|^2 (residual units)
    "init_log_std",  # SAC: log-std layer bias at start (its weights are zeroed)
    "action_noise_std",  # TD3: Gaussian exploration noise (residual units)
    "torch_threads",  # torch threads in the learner process
)


class ConfigError(ValueError):
    """A training option or hyperparameter file is invalid."""


@dataclasses.dataclass
class TrainConfig:
    """One training run (``delta4 train``)."""

    out: str
    algo: str = "sac"
    base: str = "ssmc"
    steps: int = 30_000  # SB3 timesteps = agent decisions, summed over the envs
    seed: int = 0
    alpha: float = DEFAULT_ALPHA
    rate_divider: int = DEFAULT_RATE_DIVIDER
    n_envs: int | None = None  # None: CPU count
    backend: str = "pybullet"
    disturbance: str = "paper-rig"
    trajectory: str = "circle"
    description: str | None = None  # robot description file; None: the shipped one
    duration: float | None = None  # s per training episode; None: one trajectory period
    random_trajectories: float = 0.0  # probability that an episode uses a random trajectory
    random_pool: int = 8  # how many random trajectories per env process
    # what the actor (the deployed residual) sees, and what the critic sees (SAC/TD3)
    features: tuple[str, ...] | list[str] = ("q_ref", "dq_ref", "ddq_ref")
    critic_features: tuple[str, ...] | list[str] = (
        "e",
        "e_dot",
        "eps",
        "q_ref",
        "dq_ref",
        "ddq_ref",
    )
    eval_freq: int = 5_000  # agent steps between evaluations (0: never)
    eval_backend: str = "pybullet"
    checkpoint_freq: int = 20_000  # agent steps between checkpoints (0: never)
    progress_bar: bool = True
    max_wall_s: float | None = None  # stop (and save) after this much wall time
    check_nan: bool = False  # VecCheckNan(raise_exception=True) around the training env
    hyperparameters: dict[str, Any] = dataclasses.field(default_factory=dict)
    command: str = ""

    def validate(self) -> TrainConfig:
        if self.algo not in ALGOS:
            raise ConfigError(f"unknown algorithm {self.algo!r}: choose one of {', '.join(ALGOS)}")
        if not (isinstance(self.steps, int) and self.steps > 0):
            raise ConfigError(f"--steps must be a positive integer, got {self.steps!r}")
        if not (math.isfinite(self.alpha) and 0 < self.alpha <= 2):
            raise ConfigError(f"--alpha must be in (0, 2], got {self.alpha!r}")
        if not (isinstance(self.rate_divider, int) and self.rate_divider >= 1):
            raise ConfigError(f"--rate-divider must be an integer >= 1, got {self.rate_divider!r}")
        if self.n_envs is not None and self.n_envs < 1:
            raise ConfigError(f"--n-envs must be >= 1, got {self.n_envs!r}")
        if not 0.0 <= self.random_trajectories <= 1.0:
            raise ConfigError(
                f"--random-trajectories must be a probability in [0, 1], "
                f"got {self.random_trajectories!r}"
            )
        from agents.features import check_groups

        try:
            self.features = list(check_groups(self.features))
            self.critic_features = list(check_groups(self.critic_features))
        except ValueError as exc:
            raise ConfigError(f"--features: {exc}") from None
        if not set(self.features) <= set(self.critic_features):
            raise ConfigError(
                f"the actor's features {self.features} must be a subset of the "
                f"critic's {self.critic_features}"
            )
        return self

    def observation_groups(self) -> list[str]:
        """The training env's observation: the critic's features (SAC/TD3), else the actor's."""
        return list(self.critic_features if self.algo in ("sac", "td3") else self.features)

    def actor_indices(self) -> list[int] | None:
        """Columns of the training observation the actor sees (None: all of them)."""
        groups = self.observation_groups()
        if list(self.features) == groups:
            return None
        return [4 * groups.index(g) + j for g in self.features for j in range(4)]

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in doc.items() if k in names})

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(self.to_json(), indent=2) + "\n")


def hyperparameter_path(algo: str) -> Path:
    return DATA_DIR / f"{algo}.yaml"


def load_hyperparameters(algo: str, path: str | Path | None = None) -> dict[str, Any]:
    """The YAML hyperparameters of ``algo`` (or of the file ``path``), as a dict."""
    if algo not in ALGOS:
        raise ConfigError(f"unknown algorithm {algo!r}: choose one of {', '.join(ALGOS)}")
    file = Path(path) if path is not None else hyperparameter_path(algo)
    try:
        doc = yaml.safe_load(file.read_text())
    except FileNotFoundError:
        raise ConfigError(f"hyperparameter file {file} not found") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"hyperparameter file {file} is not valid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise ConfigError(f"hyperparameter file {file} must hold a mapping, got {type(doc)}")
    return doc
