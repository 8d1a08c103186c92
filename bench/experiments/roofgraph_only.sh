#!/usr/bin/env bash
# The RoofGraphDataset-only fine-tune of one seed, the twin that every mix with generated data is paired with
# (README, "Does the generated data teach?"), and its validation tables (bench/results/roof_tables.py):
#
#   bash bench/experiments/roofgraph_only.sh SEED     -> runs/roofnet_ft_roofgraph (seed 0) or runs/roofnet_ft_roofgraph_seedSEED
#
# STEPS (default 1000) at batch 16 and peak rate 5e-4 from INIT (default runs/roofnet/roofnet.pt, what
# bench/reproduce/03_roofnet_first.sh trains and bench/experiments/usefulness.sh restores). Each stage resumes or is skipped when its
# output exists; the fine-tune counts as done when its log says "roof network written", which train-roof
# prints only for a finished run.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -ne 1 ]; then echo "usage: [STEPS=N] [INIT=ROOFNET] bash bench/experiments/roofgraph_only.sh SEED" >&2; exit 2; fi
SEED="$1"
INIT="${INIT:-runs/roofnet/roofnet.pt}"
out=runs/roofnet_ft_roofgraph; [ "$SEED" = 0 ] || out="${out}_seed$SEED"
resume=(); [ -f "$out/state.pt" ] && resume=(--resume)
mkdir -p runs
grep -qs "roof network written" "$out.log" || python3 -m engine train-roof --data data/roofgraph --init "$INIT" \
  --steps "${STEPS:-1000}" --batch 16 --lr 5e-4 --seed "$SEED" --out "$out" "${resume[@]}" > "$out.log" 2>&1
[ -f "$out/roof_tables/metrics_network.json" ] || python3 -m bench.results.roof_tables --data data/roofgraph --split val \
  --roof-checkpoint "$out/roofnet.pt" --out "$out/roof_tables" > "$out/roof_tables.txt" 2>&1
