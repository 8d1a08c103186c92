#!/usr/bin/env bash
# Step 4 of the chain (bench/reproduce/README.md): step 2's refinement retrained on the first roof network's
# start (shipped in c94cdac; the "previous refinement" that 43fcdce holds): prior_projection from step 2's
# weights, the start extruded from step 3's field of each training building, 2,000 steps at batch 8, peak
# rate 5e-4 (about 20 minutes on 2 cores), then the start chosen on 16 training buildings. Resumable.
#   bash bench/reproduce/04_refinement_field.sh [DATA] [RUN]    (default data/roofgraph, runs/aim2pc-field)
# INIT (default runs/aim2pc-projection/best.pt) and ROOFNET (default runs/roofnet/roofnet.pt) name the inputs.
set -euo pipefail
cd "$(dirname "$0")/../.."
data=${1:-data/roofgraph}
run=${2:-runs/aim2pc-field}
init=${INIT:-runs/aim2pc-projection/best.pt}
roofnet=${ROOFNET:-runs/roofnet/roofnet.pt}
resume=(); [ -f "$run/state.pt" ] && resume=(--resume)
grep -qs "model written" "$run.log" || python3 -m engine train --data "$data" --out "$run" --config aim2pc \
    --objective prior_projection --init "$init" --roofnet "$roofnet" --steps 2000 --batch 8 --lr 5e-4 \
    --checkpoint-minutes 4 --validate-buildings 0 "${resume[@]}" 2>&1 | tee "$run.log"
[ -f "$run/best.pt" ] || python3 -m bench.reproduce.sweep_start --data "$data" --checkpoint "$run/model.pt" \
    --split train --limit 16 --start-t 1 2 3 5 --start-noise 0 --roofnet "$roofnet" --write-best "$run/best.pt"
