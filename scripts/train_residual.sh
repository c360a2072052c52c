#!/usr/bin/env bash
# Reproduce the shipped residual model agents/data/residual_ssmc.zip (SSMC + SAC residual).
#
#   scripts/train_residual.sh [RUN_DIR]      (default runs/residual_ssmc)
#
# Trains on the paper circle under the default disturbance preset (paper-rig), PyBullet backend,
# one env process per CPU core (2 on the reference machine), residual at 100 Hz (rate divider
# 10) with authority alpha = 0.3 -- all defaults of `delta4 train`; hyperparameters from
# agents/data/sac.yaml. Then copies the model and its metadata into agents/data/ when
# SHIP=1 is set. An interrupted run continues with the same command plus --resume.
# See docs/residual-rl.md for what it measures and how long it takes.
set -euo pipefail
OUT="${1:-runs/residual_ssmc}"
delta4 train --base ssmc --algo sac --steps 30000 --seed 0 --eval-freq 5000 --out "$OUT" \
    ${RESUME:+--resume}
if [[ "${SHIP:-0}" == "1" ]]; then
    here="$(cd "$(dirname "$0")/.." && pwd)"
    cp "$OUT/final_model.zip" "$here/agents/data/residual_ssmc.zip"
    cp "$OUT/final_model.json" "$here/agents/data/residual_ssmc.json"
    echo "shipped $OUT/final_model.zip -> agents/data/residual_ssmc.zip"
fi
