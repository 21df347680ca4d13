#!/usr/bin/env bash
# Train the PPNN models shipped in ppnn/models/ (run from the repository root).
#
#   ppnn-water200-full  200 MeV, 200 mm water, full physics   (the study's model)
#   ppnn-water230-full  230 MeV, 200 mm water, full physics   (used on the slab phantom, as the study did)
#   ppnn-water200-em    200 MeV, 200 mm water, EM-only physics (for comparison)
#
# Training tracks come from ppnn.sim.datasets.training_config(name, n_protons, seed): the same
# set-up as the evaluation data set `name` but with a seed of the training family
# (TRAINING_SEED_BASE + seed), so a model is never evaluated on the protons it was trained on.
# About 400k tracks reach the exit for each (the fast recipe's design point; 800k samples x and y).
#
# Every model directory records its provenance in meta.json (track file, seed, track counts,
# recipe and full config, wall times, validation loss) and its loss curve in history.json;
# this script appends the command lines and wall times to ppnn/models/TRAINING_LOG.md.
#
# Usage: scripts/train_shipped_models.sh [--threads N] [--recipe fast|paper]
#   environment: PPNN_TRAIN_SEED (default 0), PYTHON (default .venv/bin/python)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
SEED=${PPNN_TRAIN_SEED:-0}
EXTRA=("$@")
mkdir -p data/tracks ppnn/models
LOG=ppnn/models/TRAINING_LOG.md

# name of the evaluation set-up | primaries (kept fraction: em 100 %, full water ~83 %) | model dir
MODELS=(
  "water200_full 480000 ppnn-water200-full"
  "water230_full 480000 ppnn-water230-full"
  "water200_em 400000 ppnn-water200-em"
)

for spec in "${MODELS[@]}"; do
  read -r name protons model <<<"$spec"
  tracks="data/tracks/train_${name}_seed${SEED}.h5"
  if [[ ! -f "$tracks" ]]; then
    echo "== simulating $tracks ($protons primaries)"
    t0=$(date +%s)
    "$PY" - "$name" "$protons" "$SEED" "$tracks" <<'PYEOF'
import sys
from ppnn.sim.datasets import training_config
from ppnn.sim.transport import simulate_to_file
name, protons, seed, out = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
simulate_to_file(training_config(name, protons, seed), out, progress=True)
PYEOF
    echo "- simulated \`$tracks\` ($name, $protons primaries, training seed $SEED): $(( $(date +%s) - t0 )) s" >> "$LOG"
  fi
  echo "== training ppnn/models/$model"
  cmd=("$PY" -m ppnn train --tracks "$tracks" --out "ppnn/models/$model" --seed "$SEED" --overwrite "${EXTRA[@]}")
  t0=$(date +%s)
  "${cmd[@]}" | tee "ppnn/models/$model.train.json"
  echo "- \`${cmd[*]}\`: $(( $(date +%s) - t0 )) s wall on $(nproc) cores, $(date -u +%Y-%m-%dT%H:%MZ)" >> "$LOG"
  mv "ppnn/models/$model.train.json" "ppnn/models/$model/train_summary.json"
done
echo "done; see $LOG and ppnn/models/*/meta.json"
