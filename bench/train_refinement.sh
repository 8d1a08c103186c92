#!/usr/bin/env bash
# Retrain the refinement on the roof network's start (README, "Reading the roof from the image"):
# from the shipped model's weights, the prior-projection objective with the start extruded from the
# roof network's field of each training building, then the start timestep chosen on 16 *training*
# buildings, written to engine/models/aim2pc_default.pt. About 20 minutes on 2 CPU cores; resumable.
#   bash bench/train_refinement.sh [PREPARED_DATA] [RUN_DIR]
set -euo pipefail
cd "$(dirname "$0")/.."
data=${1:-data/roofgraph}
run=${2:-runs/aim2pc-field}
roofnet=engine/models/roofnet_default.pt
init=${INIT:-engine/models/aim2pc_default.pt}
resume=(); [ -f "$run/state.pt" ] && resume=(--resume)
python3 -m engine train --data "$data" --out "$run" --config aim2pc --objective prior_projection --init "$init" \
    --roofnet "$roofnet" --steps "${STEPS:-2000}" --batch 8 --lr 5e-4 --checkpoint-minutes 4 --validate-buildings 0 \
    "${resume[@]}"
python3 bench/sweep_start.py --data "$data" --checkpoint "$run/model.pt" --split train --limit 16 \
    --start-t 1 2 3 5 --start-noise 0 --roofnet "$roofnet" --write-best "$run/best.pt"
