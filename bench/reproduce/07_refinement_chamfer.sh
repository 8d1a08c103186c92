#!/usr/bin/env bash
# Step 7 of the chain (bench/reproduce/README.md): the chamfer refinement, one deterministic step from the
# roof network's start (README, "The refinement"): from step 4's refinement (INIT), the aim2pc_refine
# configuration (objective chamfer: the step's two-way Chamfer distance to the truth) with the start extruded
# from ROOFNET's field of each training building, 2,000 steps at batch 8, peak rate 3e-4, a learning curve on
# 16 validation buildings every 6 minutes. About 27 minutes on 2 cores; resumable. Then its validation tables
# (both masks) and the step against its start, paired over the buildings.
#   bash bench/reproduce/07_refinement_chamfer.sh [DATA] [RUN]
#
# Not the shipped one exactly: the shipped refinement (242dfd6) was trained on the start of the roof network
# shipped until 5e88c27, which the chain does not rebuild (it was made with 1,500 buildings of a generator
# that has changed since). By default this step trains the honest equivalent on the start of the shipped
# roof network (step 6), into runs/refine_chamfer_on_shipped_roofnet. For the very start the shipped one
# saw, restore that network from git and name it:
#   git show 5e88c27:engine/models/roofnet_default.pt > runs/roofnet_until_5e88c27.pt
#   ROOFNET=runs/roofnet_until_5e88c27.pt bash bench/reproduce/07_refinement_chamfer.sh data/roofgraph runs/refine_chamfer
# EXTRA=DIR adds a prepared generated set (--extra-data).
set -euo pipefail
cd "$(dirname "$0")/../.."
data=${1:-data/roofgraph}
run=${2:-runs/refine_chamfer_on_shipped_roofnet}
roofnet=${ROOFNET:-runs/roofnet_mix_gcap1_rise_share16_until50_750/roofnet.pt}
init=${INIT:-runs/aim2pc-field/best.pt}
resume=(); [ -f "$run/state.pt" ] && resume=(--resume)
extra=(); [ -n "${EXTRA:-}" ] && extra=(--extra-data "$EXTRA")
grep -qs "model written" "$run.log" || python3 -m engine train --data "$data" --out "$run" --config aim2pc_refine \
    --init "$init" --roofnet "$roofnet" --steps "${STEPS:-2000}" --batch 8 --lr 3e-4 --checkpoint-minutes 4 \
    --validate-buildings 16 --validate-minutes 6 "${extra[@]}" "${resume[@]}" 2>&1 | tee "$run.log"
[ -f "$run/tables/metrics_network.json" ] || python3 -m bench.results.roof_tables --data "$data" --split val \
    --checkpoint "$run/model.pt" --roof-checkpoint "$roofnet" --out "$run/tables"
for masks in label network; do
    python3 -m bench.results.compare_reports "$run/tables/metrics_$masks.json" "$run/tables/metrics_$masks.json" \
        --row start --row-b model
done
