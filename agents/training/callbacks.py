"""Callbacks of a run: the paper's metrics every ``eval_freq`` agent steps, checkpoints."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

from agents.config import TrainConfig
from agents.residual_policy import ResidualPolicy
from agents.training.run_dir import OFF_POLICY, _append_csv, _csv_steps, _prune_checkpoints

log = logging.getLogger(__name__)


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
        """Every ``eval_freq`` agent steps: tracking / sync RMSE on one full period of the
        training trajectory (the paper circle by default)."""

        def __init__(self) -> None:
            super().__init__()
            self.next_eval = 0
            self.env = None
            self.start = time.perf_counter()
            self.eval_wall = wall_offset[1]

        def _on_training_start(self) -> None:
            from delta4_env.env import Delta4TrackEnv

            self.env = Delta4TrackEnv(
                trajectory=config.trajectory,
                disturbance=config.disturbance,
                backend=config.eval_backend,
                description=config.description,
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
                log.warning("--max-minutes reached at %d agent steps", self.num_timesteps)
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
