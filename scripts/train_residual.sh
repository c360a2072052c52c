#!/usr/bin/env bash
# Reproduce the shipped residual model agents/data/residual_ssmc.zip (SSMC + SAC residual).
#
#   scripts/train_residual.sh [RUN_DIR]      (default runs/residual_ssmc)
#
# Ten seeds (0-9) as Ray Tune trials, each trained on the analytic model's batched env (16 envs
# in one process) on the paper circle under paper-rig, at the rig's torque authority (1.0 =
# the drives' command full scale, 1.3 N*m), residual at 100 Hz with alpha 0.9 -- all defaults
# of `delta4 train` but the backend; hyperparameters from agents/data/sac.yaml. RUN_DIR gets
# one directory per seed and the report (report.md / report.json: IQM with its 95 %
# stratified-bootstrap CI and the probability of improvement over SSMC on the four built-in
# trajectories; learning_curves.png). With SHIP=1 the median seed is copied to agents/data/
# and every README/docs figure of SSMC+RL is rewritten from the files (scripts/ship_residual.py).
# An interrupted run continues with RESUME=1.
set -euo pipefail
OUT="${1:-runs/residual_ssmc}"
delta4 train --seeds 0-9 --backend analytic --eval-backend analytic --steps 30000 \
    --eval-freq 2500 --out "$OUT" ${RESUME:+--resume}
if [[ "${SHIP:-0}" == "1" ]]; then
    here="$(cd "$(dirname "$0")/.." && pwd)"
    python "$here/scripts/ship_residual.py" "$OUT"
fi
