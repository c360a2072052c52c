"""One training run from start to saved model (or resumed from its newest checkpoint)."""

from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

from agents.config import ConfigError, TrainConfig, load_hyperparameters
from agents.training.callbacks import _callbacks
from agents.training.envs import make_vec_env
from agents.training.model import algorithm_class, build_model, td3_noise
from agents.training.plots import plot_learning_curve
from agents.training.run_dir import (
    OFF_POLICY,
    _check_resume,
    _save_checkpoint,
    latest_checkpoint,
    model_metadata,
    read_csv,
    save_model,
)

log = logging.getLogger(__name__)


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
                log.warning("no checkpoint in %s, starting afresh", out / "checkpoints")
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
            log.warning("learning curve not drawn: %s", exc)
    return TrainResult(out, path, int(model.num_timesteps), wall, rows)
