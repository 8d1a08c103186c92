#!/usr/bin/env bash
# Trains the shipped default model on the training split in two stages, picks where its reverse
# process starts on 16 training buildings (bench/reproduce/sweep_start.py), writes
# engine/models/aim2pc_default.pt and scores it on the validation split.
# Resumable: run it again after any interruption.
#   bash bench/reproduce/02_refinement_hip.sh [PREPARED_DATA] [RUN_DIR]
set -euo pipefail
cd "$(dirname "$0")/../.."
data=${1:-data/roofgraph}
run=${2:-runs/aim2pc}
[ -f "$data/index.json" ] || python3 -m engine prepare --source ../shared/datasets/RoofGraphDataset --out "$data"

# Stage 1: denoise the ground truth (timesteps below the configuration's start_t).
resume=(); [ -f "$run/state.pt" ] && resume=(--resume)
python3 -m engine train --data "$data" --out "$run" --config aim2pc --steps 5500 --batch 8 "${resume[@]}"

# Stage 2: from stage 1's weights, learn the correction from the noised prior to the truth.
resume=(); [ -f "$run-projection/state.pt" ] && resume=(--resume)
python3 -m engine train --data "$data" --out "$run-projection" --config aim2pc --objective prior_projection \
    --init "$run/model.pt" --steps 2400 --batch 8 --lr 1e-3 --checkpoint-minutes 4 --validate-buildings 0 "${resume[@]}"

python3 -m bench.reproduce.sweep_start --data "$data" --checkpoint "$run-projection/model.pt" --split train --limit 16 \
    --start-t 1 2 3 5 10 --start-noise 0 --write-best engine/models/aim2pc_default.pt
python3 -m engine evaluate --data "$data" --split val --out "$run-projection/val_metrics.json"
