"""``delta4 train``: residual RL on top of a classical controller with stable-baselines3.

One run writes into its directory ``DIR``:

- ``config.json``: the :class:`~agents.config.TrainConfig` (``--resume`` checks it);
- ``tb/``: TensorBoard logs (SB3's, plus ``eval/*``: the paper's metrics);
- ``eval.csv``: one row per evaluation (agent steps, inner 1 kHz steps, wall time since the
  start of the run and the part of it spent evaluating, mean and per-joint tracking /
  synchronization RMSE in deg on the full paper circle);
- ``checkpoints/step_<N>/``: every ``checkpoint_freq`` agent steps and at the end, the model,
  replay buffer, RNG states, the envs' replay logs, config and run state, written whole or not
  at all (:mod:`.checkpoint`); ``--resume`` continues from the newest whole one and reproduces
  the uninterrupted run bit for bit;
- ``final_model.zip`` + ``final_model.json`` (metadata), ``learning_curve.png``.

The policy's output layer starts at zero (SAC: mean layer weights and bias = 0, so the
deterministic action tanh(0) = 0; TD3: last actor layer = 0; PPO: ``action_net`` = 0), so the
first evaluation is the base controller's exactly.

Modules: :mod:`.envs` (training envs, the learner's reward), :mod:`.model` (the SB3 model),
:mod:`.callbacks` (evaluation, checkpoint and stop boundaries), :mod:`.checkpoint` (atomic
checkpoints), :mod:`.atomic` (whole-or-absent files), :mod:`.run_dir` (CSV, resume checks,
saved models), :mod:`.run` (:func:`train`), :mod:`.plots`.
"""

from agents.training.callbacks import evaluate_model
from agents.training.envs import (
    Replayable,
    TrainingReward,
    gamma_for,
    make_env_fn,
    make_inner_env,
    make_vec_env,
    reward_weights,
)
from agents.training.model import (
    algorithm_class,
    build_model,
    policy_class,
    sb3_kwargs,
    td3_noise,
    zero_output_layer,
)
from agents.training.plots import plot_learning_curve
from agents.training.run import TrainResult, train
from agents.training.run_dir import (
    CHECKPOINT_RE,
    CSV_FIELDS,
    OFF_POLICY,
    latest_checkpoint,
    model_metadata,
    read_csv,
    save_model,
)

__all__ = [
    "CHECKPOINT_RE",
    "CSV_FIELDS",
    "OFF_POLICY",
    "Replayable",
    "TrainResult",
    "TrainingReward",
    "algorithm_class",
    "build_model",
    "evaluate_model",
    "gamma_for",
    "latest_checkpoint",
    "make_env_fn",
    "make_inner_env",
    "make_vec_env",
    "model_metadata",
    "plot_learning_curve",
    "policy_class",
    "read_csv",
    "reward_weights",
    "save_model",
    "sb3_kwargs",
    "td3_noise",
    "train",
    "zero_output_layer",
]
