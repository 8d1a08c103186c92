#!/usr/bin/env bash
# Step 3 of the chain (bench/reproduce/README.md): the first roof network, RoofGraphDataset only (shipped in
# 15ea387; 4,000 steps at batch 16, 74 min on the 2 cores, 123 CPU minutes). It is the parent of the shipped
# roof network (step 6), not the shipped one. Re-running resumes the run; the learning curve is in
# RUN/metrics.jsonl. Extra arguments go to train-roof.
#   bash bench/reproduce/03_roofnet_first.sh          (DATA=data/roofgraph RUN=runs/roofnet)
# To skip the 123 CPU minutes, restore that network from the commit that shipped it instead (what
# bench/experiments/usefulness.sh does):
#   mkdir -p runs/roofnet && git show 15ea387:engine/models/roofnet_default.pt > runs/roofnet/roofnet.pt
set -euo pipefail
cd "$(dirname "$0")/../.."
DATA=${DATA:-data/roofgraph}
RUN=${RUN:-runs/roofnet}
mkdir -p "$(dirname "$RUN")"
resume=()
[ -f "$RUN/state.pt" ] && resume=(--resume)
[ -f "$RUN/roofnet.pt" ] && [ ! -f "$RUN/state.pt" ] && { echo "$RUN/roofnet.pt is there (restored): kept"; exit 0; }
grep -qs "roof network written" "$RUN.log" || python3 -m engine train-roof --data "$DATA" --out "$RUN" \
    --steps 4000 --batch 16 "${resume[@]}" "$@" 2>&1 | tee "$RUN.log"
