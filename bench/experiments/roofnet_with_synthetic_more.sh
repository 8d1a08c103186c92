#!/usr/bin/env bash
# Do more steps with the generated data mend shed roofs and the RoofGraphDataset's F-scores?
# (README, "Does the generated data teach?"; run after bench/experiments/roofnet_with_synthetic.sh)
#
#   bash bench/experiments/roofnet_with_synthetic_more.sh [STEPS]     (default 1000)
#
# Continues the fine-tune with generated data for STEPS more (a fresh schedule at the same peak rate, seed 1,
# all threads), then scores it on the held-out generated set beside the two networks of the comparison, and
# on the RoofGraphDataset's validation split with label masks, paired against the RoofGraph-only fine-tune.
# Not the comparison's equal budget: it tells whether more of the same helps, not which data is better.
set -euo pipefail
cd "$(dirname "$0")/../.."
STEPS="${1:-1000}"
OUT=runs/roofnet_ft_synthetic_more
resume=()
[ -f "$OUT/state.pt" ] && resume=(--resume)
python3 -m engine train-roof --data data/roofgraph --init runs/roofnet_ft_synthetic/roofnet.pt \
  --extra-data data/synthetic_train_prepared --steps "$STEPS" --batch 16 --lr 5e-4 --seed 1 \
  --validate-buildings 0 --out "$OUT" "${resume[@]}"
python3 -m bench.results.synthetic_roofs --data data/synthetic_test_prepared --source data/synthetic_test \
  --roofnet runs/roofnet_ft_roofgraph/roofnet.pt --label roofgraph_only \
  --roofnet "$OUT/roofnet.pt" --label with_synthetic_more --out "$OUT/synthetic_roofs.json" &
scoring=$!
python3 -m engine evaluate --data data/roofgraph --split val --steps 0 --masks label \
  --roof-checkpoint "$OUT/roofnet.pt" --out "$OUT/val_label.json"
wait "$scoring"
python3 -m bench.results.compare_reports runs/roofnet_ft_roofgraph/roof_tables/metrics_label.json "$OUT/val_label.json" --row start
