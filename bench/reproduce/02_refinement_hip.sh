#!/usr/bin/env bash
# Step 2 of the chain (bench/reproduce/README.md): the first release's refinement (shipped in 61cb50b), on the
# hip rule's start. Stage 1 denoises the ground truth (5,500 steps, 49 min on 2 cores); stage 2 starts from its
# EMA weights and learns the correction from the noised hip prior to the truth (prior_projection, 2,400 steps,
# 21 min); the start is then chosen on 16 *training* buildings (bench/reproduce/sweep_start.py) and written
# to RUN-projection/best.pt. Resumable: run it again after any interruption.
#   bash bench/reproduce/02_refinement_hip.sh [DATA] [RUN]      (default data/roofgraph, runs/aim2pc)
set -euo pipefail
cd "$(dirname "$0")/../.."
data=${1:-data/roofgraph}
run=${2:-runs/aim2pc}

resume=(); [ -f "$run/state.pt" ] && resume=(--resume)
grep -qs "model written" "$run.log" || python3 -m engine train --data "$data" --out "$run" --config aim2pc \
    --steps 5500 --batch 8 "${resume[@]}" 2>&1 | tee "$run.log"

resume=(); [ -f "$run-projection/state.pt" ] && resume=(--resume)
grep -qs "model written" "$run-projection.log" || python3 -m engine train --data "$data" --out "$run-projection" \
    --config aim2pc --objective prior_projection --init "$run/model.pt" --steps 2400 --batch 8 --lr 1e-3 \
    --checkpoint-minutes 4 --validate-buildings 0 "${resume[@]}" 2>&1 | tee "$run-projection.log"

[ -f "$run-projection/best.pt" ] || python3 -m bench.reproduce.sweep_start --data "$data" --roof hip \
    --checkpoint "$run-projection/model.pt" --split train --limit 16 --start-t 1 2 3 5 10 --start-noise 0 \
    --write-best "$run-projection/best.pt"
