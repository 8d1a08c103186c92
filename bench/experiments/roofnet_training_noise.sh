#!/usr/bin/env bash
# How far apart are two fine-tunes that differ only in their seed? The noise of training itself, beside
# which "the generated data costs the validation split X" is read (README, "Does the generated data teach?").
#
#   bash bench/experiments/roofnet_training_noise.sh [STEPS]      (after bench/experiments/roofnet_with_synthetic.sh; default 1000)
#
# Repeats that script's RoofGraphDataset-only fine-tune with --seed 1 (bench/experiments/roofgraph_only.sh 1),
# scores it on the validation split (bench/results/roof_tables.py) and on the held-out generated set
# (bench/results/synthetic_roofs.py), and compares it with the seed-0 twin building by building.
set -euo pipefail
cd "$(dirname "$0")/../.."
STEPS="${1:-1000}"
out=runs/roofnet_ft_roofgraph_seed1
STEPS="$STEPS" bash bench/experiments/roofgraph_only.sh 1
python3 -m bench.results.synthetic_roofs --data data/synthetic_test_prepared --source data/synthetic_test \
  --roofnet runs/roofnet_ft_roofgraph/roofnet.pt --label roofgraph_only \
  --roofnet "$out/roofnet.pt" --label roofgraph_only_seed1 --out "$out/synthetic_roofs.json" > "$out/synthetic_roofs.txt"
cat "$out/roof_tables.txt" "$out/synthetic_roofs.txt"
for masks in label network; do
  echo "RoofGraphDataset val, $masks masks, the field alone: seed 0 (A) against seed 1 (B)"
  python3 -m bench.results.compare_reports "runs/roofnet_ft_roofgraph/roof_tables/metrics_$masks.json" \
    "$out/roof_tables/metrics_$masks.json" --row start
done
