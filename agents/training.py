"""``delta4 train``: residual RL on top of a classical controller with stable-baselines3.

One run writes into its directory ``DIR``:

- ``config.json``: the :class:`~agents.config.TrainConfig` (``--resume`` checks it);
- ``tb/``: TensorBoard logs (SB3's, plus ``eval/*``: the paper's metrics);
- ``eval.csv``: one row per evaluation (agent steps, inner 1 kHz steps, wall time since the
  start of the run and the part of it spent evaluating, mean and per-joint tracking /
  synchronization RMSE in deg on the full paper circle);
- ``checkpoints/``: periodic ``model_<steps>_steps.zip`` (+ the replay buffer of off-policy
  algorithms), what ``--resume`` continues from;
- ``final_model.zip`` + ``final_model.json`` (metadata), ``learning_curve.png``.

The policy's output layer starts at zero (SAC: mean layer weights and bias = 0, so the
deterministic action tanh(0) = 0; TD3: last actor layer = 0; PPO: ``action_net`` = 0), so the
first evaluation is the base controller's exactly.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from agents import features as feat
from agents.config import (
    OWN_KEYS,
    ConfigError,
    TrainConfig,
    load_hyperparameters,
)
from agents.residual_policy import FORMAT, ResidualPolicy, metadata_path
from agents.residual_wrapper import ResidualWrapper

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


# ---- environment -----------------------------------------------------------------------------
class TrainingReward(gym.Wrapper):
    """The learner's reward: ``scale`` x the mean inner-step env reward, clipped at ``-clip``;
    a termination (joint limit, broken loop) costs the worst return left, ``-clip / (1-gamma)``.

    ``rate_weight`` > 0 also charges ``rate_weight * |r_t - r_{t-1}|^2`` for the change of the
    residual between decisions: a residual that follows sensor noise (the encoder's
    quantization) adds torque chatter that raises the synchronization error, a smooth one
    (feed-forward-like) is free. The env reward (deg^2, summed over the held steps) stays in
    ``info["env_reward"]``.
    """

    def __init__(
        self,
        env: gym.Env,
        scale: float,
        clip: float,
        gamma: float,
        per_step: int,
        rate_weight: float = 0.0,
    ):
        super().__init__(env)
        self.scale, self.clip, self.per_step = float(scale), float(clip), int(per_step)
        self.rate_weight = float(rate_weight)
        self.termination_penalty = -self.clip / (1.0 - gamma)
        self._last: np.ndarray | None = None

    def reset(self, **kwargs: Any) -> tuple[np.ndarray, dict[str, Any]]:
        self._last = None
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["env_reward"] = reward
        n = max(1, int(info.get("inner_steps", self.per_step)))
        r = max(self.scale * float(reward) / n, -self.clip) if math.isfinite(reward) else -self.clip
        residual = info.get("residual")
        if self.rate_weight and residual is not None:
            if self._last is not None:
                r -= self.rate_weight * float(np.sum(np.square(residual - self._last)))
            self._last = np.array(residual, dtype=np.float64)
        if terminated:
            r = self.termination_penalty
        return obs, r, terminated, truncated, info


def gamma_for(config: TrainConfig, hyper: dict[str, Any], control_dt: float = 1e-3) -> float:
    """``gamma`` of the YAML, else exp(-agent_dt / horizon_s)."""
    if "gamma" in hyper:
        return float(hyper["gamma"])
    horizon = float(hyper.get("horizon_s", 0.2))
    return math.exp(-config.rate_divider * control_dt / horizon)


def reward_weights(hyper: dict[str, Any]) -> dict[str, float]:
    """The env's reward weights for training (YAML ``tracking_weight``, ``sync_weight``)."""
    return {
        "tracking": float(hyper.get("tracking_weight", 1.0)),
        "sync": float(hyper.get("sync_weight", 1.0)),
        "effort": 0.0,
    }


def make_inner_env(config: TrainConfig, rank: int) -> gym.Env:
    """The Delta4Track env (or trajectory pool) one training process steps."""
    from delta4_env.env import Delta4TrackEnv

    kwargs = {
        "backend": config.backend,
        "disturbance": config.disturbance,
        "duration": config.duration,
        "reward_weights": reward_weights(config.hyperparameters),
    }
    if config.random_trajectories <= 0.0:
        return Delta4TrackEnv(trajectory=config.trajectory, **kwargs)
    from agents.trajectories import TrajectoryPoolEnv, random_trajectory
    from delta4_env.description import load

    rng = np.random.default_rng([config.seed, rank, 7])
    pool = [random_trajectory(rng, load()) for _ in range(config.random_pool)]
    p = config.random_trajectories
    weights = [1.0 - p] + [p / len(pool)] * len(pool)
    return TrajectoryPoolEnv([config.trajectory, *pool], weights, kwargs)


def make_env_fn(config: TrainConfig, hyper: dict[str, Any], rank: int) -> Callable[[], gym.Env]:
    gamma = gamma_for(config, hyper)

    def make() -> gym.Env:
        from stable_baselines3.common.monitor import Monitor

        env = ResidualWrapper(
            make_inner_env(config, rank),
            base=config.base,
            alpha=config.alpha,
            rate_divider=config.rate_divider,
            features=config.observation_groups(),
        )
        env = TrainingReward(
            env,
            hyper.get("reward_scale", 10.0),
            hyper.get("reward_clip", 20.0),
            gamma,
            config.rate_divider,
            hyper.get("residual_rate_weight", 0.0),
        )
        return Monitor(env)

    return make


def make_vec_env(config: TrainConfig, hyper: dict[str, Any]) -> Any:
    """SubprocVecEnv over ``n_envs`` processes (DummyVecEnv for 1), optionally VecCheckNan."""
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecCheckNan

    n = config.n_envs or os.cpu_count() or 1
    fns = [make_env_fn(config, hyper, rank) for rank in range(n)]
    venv = DummyVecEnv(fns) if n == 1 else SubprocVecEnv(fns)
    if config.check_nan:
        venv = VecCheckNan(venv, raise_exception=True)
    return venv


# ---- model --------------------------------------------------------------------------------------
def algorithm_class(algo: str) -> Any:
    import stable_baselines3 as sb3

    return {"sac": sb3.SAC, "td3": sb3.TD3, "ppo": sb3.PPO}[algo]


def sb3_kwargs(config: TrainConfig, hyper: dict[str, Any], n_envs: int) -> dict[str, Any]:
    """The SB3 constructor arguments from the YAML (our own keys removed, gamma derived)."""
    kwargs = {k: v for k, v in hyper.items() if k not in OWN_KEYS}
    kwargs["gamma"] = gamma_for(config, hyper)
    kwargs["policy_kwargs"] = dict(kwargs.get("policy_kwargs") or {})
    if config.algo == "td3":
        kwargs["action_noise"] = td3_noise(hyper, n_envs)
    if config.algo == "ppo" and "n_steps" in kwargs:
        # the YAML's n_steps is per rollout over all envs; SB3's is per env
        kwargs["n_steps"] = max(1, int(kwargs["n_steps"]) // n_envs)
    return kwargs


def td3_noise(hyper: dict[str, Any], n_envs: int) -> Any:
    from stable_baselines3.common.noise import NormalActionNoise, VectorizedActionNoise

    sigma = float(hyper.get("action_noise_std", 0.1))
    noise = NormalActionNoise(np.zeros(4), sigma * np.ones(4))
    return VectorizedActionNoise(noise, n_envs) if n_envs > 1 else noise


def zero_output_layer(model: Any, init_log_std: float | None = None) -> None:
    """Start the policy at a zero residual: its output layer's weights and bias = 0.

    SAC: ``actor.mu`` = 0 (mean 0, deterministic action tanh(0) = 0) and ``actor.log_std``
    weights 0 with bias ``init_log_std`` (a state-independent start). TD3: the last Linear of
    ``actor.mu`` = 0, copied to ``actor_target``. PPO: ``action_net`` = 0.
    """
    import torch as th

    algo = type(model).__name__.lower()
    with th.no_grad():
        if algo == "sac":
            layers = [model.actor.mu]
            if init_log_std is not None and isinstance(model.actor.log_std, th.nn.Linear):
                model.actor.log_std.weight.zero_()
                model.actor.log_std.bias.fill_(float(init_log_std))
        elif algo == "td3":
            layers = [[m for m in model.actor.mu if isinstance(m, th.nn.Linear)][-1]]
        elif algo == "ppo":
            layers = [model.policy.action_net]
        else:
            raise ValueError(f"unsupported algorithm {algo!r}")
        for layer in layers:
            layer.weight.zero_()
            layer.bias.zero_()
        if algo == "td3":
            model.actor_target.load_state_dict(model.actor.state_dict())


def policy_class(config: TrainConfig, kwargs: dict[str, Any]) -> Any:
    """``MlpPolicy``, or for an actor that sees part of the observation the partial policies
    of :mod:`agents.policies` (``actor_indices`` added to ``kwargs["policy_kwargs"]``)."""
    indices = config.actor_indices()
    if indices is None:
        return "MlpPolicy"
    from agents.policies import PartialSACPolicy, PartialTD3Policy

    kwargs["policy_kwargs"]["actor_indices"] = indices
    return {"sac": PartialSACPolicy, "td3": PartialTD3Policy}[config.algo]


def build_model(config: TrainConfig, hyper: dict[str, Any], venv: Any, tb_dir: Path) -> Any:
    cls = algorithm_class(config.algo)
    kwargs = sb3_kwargs(config, hyper, venv.num_envs)
    policy = policy_class(config, kwargs)
    try:
        model = cls(
            policy,
            venv,
            seed=config.seed,
            device="cpu",
            tensorboard_log=str(tb_dir),
            verbose=0,
            **kwargs,
        )
    except TypeError as exc:
        raise ConfigError(f"bad {config.algo}.yaml hyperparameter: {exc}") from None
    zero_output_layer(model, hyper.get("init_log_std"))
    return model


# ---- evaluation callback ---------------------------------------------------------------------
def evaluate_model(model: Any, config: TrainConfig, env: Any) -> Any:
    """The deployable predictor of the model's current weights on one full episode of ``env``."""
    import baselines
    from delta4_env.evaluation import run_episode

    base = baselines.make(config.base, dt=env.dt, description=env.description)
    policy = ResidualPolicy.from_model(
        model, base, config.alpha, config.rate_divider, env.description, config.features
    )
    return run_episode(env, policy, seed=0)


def _callbacks(
    config: TrainConfig, out: Path, wall_offset: tuple[float, float], n_envs: int
) -> list[Any]:
    from stable_baselines3.common.callbacks import BaseCallback, CheckpointCallback

    class PrunedCheckpoints(CheckpointCallback):
        """SB3's CheckpointCallback keeping only the newest ``keep`` checkpoints (buffers are
        tens of MB each)."""

        keep = 2

        def _on_step(self) -> bool:
            result = super()._on_step()
            if self.n_calls % self.save_freq == 0:
                _prune_checkpoints(Path(self.save_path), self.keep)
            return result

    class PaperMetrics(BaseCallback):
        """Every ``eval_freq`` agent steps: tracking / sync RMSE on the full paper circle."""

        def __init__(self) -> None:
            super().__init__()
            self.next_eval = 0
            self.env = None
            self.start = time.perf_counter()
            self.eval_wall = wall_offset[1]

        def _on_training_start(self) -> None:
            from delta4_env.env import Delta4TrackEnv

            self.env = Delta4TrackEnv(
                trajectory="circle", disturbance=config.disturbance, backend=config.eval_backend
            )
            self.start = time.perf_counter()
            self.next_eval = self.num_timesteps + config.eval_freq
            if config.eval_freq > 0 and self.num_timesteps not in _csv_steps(out / "eval.csv"):
                self._evaluate()  # step 0: the base controller exactly (zero output layer)

        def _evaluate(self) -> None:
            t0 = time.perf_counter()
            result = evaluate_model(self.model, config, self.env)
            self.eval_wall += time.perf_counter() - t0
            wall = wall_offset[0] + time.perf_counter() - self.start
            row = {
                "timesteps": self.num_timesteps,
                "inner_steps": self.num_timesteps * config.rate_divider,
                "wall_s": round(wall, 2),
                "eval_wall_s": round(self.eval_wall, 2),
                "tracking_rmse_deg": result.mean_tracking_deg,
                "sync_rmse_deg": result.mean_sync_deg,
                **{f"tracking_j{j + 1}": v for j, v in enumerate(result.tracking_rmse_deg)},
                **{
                    k: v
                    for k, v in zip(
                        ("sync_12", "sync_23", "sync_34", "sync_41"),
                        result.sync_rmse_deg,
                        strict=True,
                    )
                },
                "terminated": int(result.terminated),
            }
            _append_csv(out / "eval.csv", row)
            self.logger.record("eval/tracking_rmse_deg", result.mean_tracking_deg)
            self.logger.record("eval/sync_rmse_deg", result.mean_sync_deg)
            self.logger.record("eval/terminated", int(result.terminated))
            self.logger.record("eval/train_wall_s", wall)
            self.logger.dump(self.num_timesteps)

        def _on_step(self) -> bool:
            if config.eval_freq > 0 and self.num_timesteps >= self.next_eval:
                self._evaluate()
                while self.next_eval <= self.num_timesteps:
                    self.next_eval += config.eval_freq
            if config.max_wall_s and time.perf_counter() - self.start + wall_offset[0] > (
                config.max_wall_s
            ):
                print(f"delta4 train: --max-minutes reached at {self.num_timesteps} steps")
                return False
            return True

        def _on_training_end(self) -> None:
            if config.eval_freq > 0 and self.num_timesteps not in _csv_steps(out / "eval.csv"):
                self._evaluate()
            if self.env is not None:
                self.env.close()

    callbacks: list[Any] = [PaperMetrics()]
    if config.checkpoint_freq > 0:
        callbacks.append(
            PrunedCheckpoints(
                save_freq=max(1, config.checkpoint_freq // n_envs),
                save_path=str(out / "checkpoints"),
                name_prefix="model",
                save_replay_buffer=config.algo in OFF_POLICY,
            )
        )
    return callbacks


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


# ---- saving -------------------------------------------------------------------------------------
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


# ---- the run ------------------------------------------------------------------------------------
@dataclasses.dataclass
class TrainResult:
    out: Path
    model_path: Path
    timesteps: int
    wall_s: float
    evaluations: list[dict[str, float]]


def train(
    config: TrainConfig, resume: bool = False, hyperparameter_file: str | Path | None = None
) -> TrainResult:
    """Run (or with ``resume`` continue) one training run; returns where the model is."""
    config.validate()
    out = Path(config.out)
    hyper = load_hyperparameters(config.algo, hyperparameter_file)
    hyper.update(config.hyperparameters)
    config.hyperparameters = hyper
    if resume:
        _check_resume(config, out)
    elif (out / "config.json").exists() and latest_checkpoint(out):
        raise ConfigError(
            f"{out} already holds a run: pass --resume to continue it or choose another --out"
        )
    out.mkdir(parents=True, exist_ok=True)
    import torch as th

    th.set_num_threads(int(hyper.get("torch_threads", 1)))
    venv = make_vec_env(config, hyper)
    tb_dir = out / "tb"
    wall_offset = (0.0, 0.0)
    try:
        checkpoint = latest_checkpoint(out) if resume else None
        if checkpoint is not None:
            model_zip, buffer = checkpoint
            cls = algorithm_class(config.algo)
            model = cls.load(str(model_zip), env=venv, device="cpu", tensorboard_log=str(tb_dir))
            if buffer is not None and config.algo in OFF_POLICY:
                model.load_replay_buffer(str(buffer))
            if config.algo == "td3":
                model.action_noise = td3_noise(hyper, venv.num_envs)
            rows = read_csv(out / "eval.csv")
            done = [r for r in rows if r["timesteps"] <= model.num_timesteps]
            if done:
                wall_offset = (done[-1]["wall_s"], done[-1]["eval_wall_s"])
        else:
            if resume:
                print(f"delta4 train: no checkpoint in {out / 'checkpoints'}, starting afresh")
            model = build_model(config, hyper, venv, tb_dir)
            for stale in ("eval.csv",):
                (out / stale).unlink(missing_ok=True)
        config.save(out / "config.json")
        remaining = config.steps - int(model.num_timesteps)
        start = time.perf_counter()
        if remaining > 0:
            callbacks = _callbacks(config, out, wall_offset, venv.num_envs)
            try:
                model.learn(
                    total_timesteps=remaining,
                    callback=callbacks,
                    reset_num_timesteps=checkpoint is None,
                    tb_log_name="run",
                    progress_bar=config.progress_bar,
                )
            except KeyboardInterrupt:
                _save_checkpoint(model, out, config)
                raise
        wall = wall_offset[0] + time.perf_counter() - start
        path = save_model(model, out / "final_model.zip", model_metadata(config, model, wall))
    finally:
        venv.close()
    rows = read_csv(out / "eval.csv")
    if rows:
        try:
            plot_learning_curve(out / "eval.csv", out / "learning_curve.png")
        except Exception as exc:  # a figure must never lose a trained model
            print(f"delta4 train: learning curve not drawn: {exc}")
    return TrainResult(out, path, int(model.num_timesteps), wall, rows)


def _save_checkpoint(model: Any, out: Path, config: TrainConfig) -> None:
    folder = out / "checkpoints"
    folder.mkdir(parents=True, exist_ok=True)
    n = int(model.num_timesteps)
    model.save(str(folder / f"model_{n}_steps.zip"))
    if config.algo in OFF_POLICY:
        model.save_replay_buffer(str(folder / f"model_replay_buffer_{n}_steps.pkl"))


# ---- learning curve -----------------------------------------------------------------------------
def plot_learning_curve(
    csv_path: str | Path,
    png_path: str | Path,
    compare: dict[str, str | Path] | None = None,
    label: str = "this run",
) -> Path:
    """Left: this run's tracking / sync RMSE on the paper circle against simulated steps.
    Right: tracking RMSE against wall time, for this run and the ``compare`` runs
    (label -> eval.csv), e.g. rate dividers. Grey: the base controller (step 0); red: 0.7x.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_csv(Path(csv_path))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    x = np.array([r["inner_steps"] for r in rows]) / 1e6
    tr = np.array([r["tracking_rmse_deg"] for r in rows])
    sy = np.array([r["sync_rmse_deg"] for r in rows])
    axes[0].plot(x, tr, marker="o", ms=3, label="tracking (mean of 4 joints)")
    axes[0].plot(x, sy, marker="s", ms=3, label="synchronization (mean of 4 pairs)")
    if len(rows):
        axes[0].axhline(tr[0], color="grey", lw=0.8, ls=":", label="base controller, tracking")
        axes[0].axhline(sy[0], color="grey", lw=0.8, ls="--", label="base controller, sync")
        axes[0].axhline(0.7 * tr[0], color="red", lw=0.8, ls=":", label="0.7 x base tracking")
    axes[0].set_xlabel("simulated 1 kHz steps (millions)")
    axes[0].set_title("this run", fontsize=9)
    runs = {label: csv_path, **(compare or {})}
    for label, path in runs.items():
        rr = read_csv(Path(path))
        if rr:
            wall = np.array([r["wall_s"] for r in rr]) / 60.0
            axes[1].plot(wall, [r["tracking_rmse_deg"] for r in rr], marker="o", ms=3, label=label)
    if len(rows):
        axes[1].axhline(0.7 * tr[0], color="red", lw=0.8, ls=":")
    axes[1].set_xlabel("wall time since the start of the run (min, evaluations included)")
    axes[1].set_title("tracking RMSE against wall time", fontsize=9)
    for ax in axes:
        ax.set_ylabel("RMSE on the paper circle (deg)")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle(
        "Residual RL on top of SSMC: paper circle, paper-rig preset, seed 0, "
        "deterministic evaluation",
        fontsize=10,
    )
    fig.savefig(png_path, dpi=100)
    plt.close(fig)
    return Path(png_path)
