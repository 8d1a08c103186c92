#!/usr/bin/env bash
# Retrain the refinement on the roof network's start (README, "The refinement"): from a refinement's (INIT, default the shipped one)
# weights, the chamfer objective (the one deterministic step from the clean start, scored by its two-way
# Chamfer distance to the truth) with the start extruded from the roof network's field of each training
# building, 2,000 steps at batch 8, a learning curve on 16 validation buildings every 6 minutes. About 25
# minutes on 2 CPU cores; resumable. Then scores it on the validation split (both tables) and compares the
# step with its start, paired over the buildings.
#   bash bench/reproduce/07_refinement_chamfer.sh [PREPARED_DATA] [RUN_DIR]
# The shipped one started from the previous (prior_projection) refinement:
#   git show 43fcdce:engine/models/aim2pc_default.pt > runs/aim2pc_prior_projection.pt
#   INIT=runs/aim2pc_prior_projection.pt bash bench/reproduce/07_refinement_chamfer.sh
# EXTRA=DIR adds a prepared generated set (--extra-data).
set -euo pipefail
cd "$(dirname "$0")/../.."
data=${1:-data/roofgraph}
run=${2:-runs/refine_chamfer}
roofnet=engine/models/roofnet_default.pt
init=${INIT:-engine/models/aim2pc_default.pt}
resume=(); [ -f "$run/state.pt" ] && resume=(--resume)
extra=(); [ -n "${EXTRA:-}" ] && extra=(--extra-data "$EXTRA")
python3 -m engine train --data "$data" --out "$run" --config aim2pc --objective chamfer --init "$init" \
    --roofnet "$roofnet" --steps "${STEPS:-2000}" --batch 8 --lr 3e-4 --checkpoint-minutes 4 \
    --validate-buildings 16 --validate-minutes 6 "${extra[@]}" "${resume[@]}"
python3 -m bench.results.roof_tables --data "$data" --split val --checkpoint "$run/model.pt" --out "$run/tables"
for masks in label network; do
    python3 -m bench.results.compare_reports "$run/tables/metrics_$masks.json" "$run/tables/metrics_$masks.json" \
        --row start --row-b model
done
