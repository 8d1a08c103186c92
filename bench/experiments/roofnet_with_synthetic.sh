#!/usr/bin/env bash
# Does the generated data teach the roof network? (README, "Does the generated data teach?")
#
#   bash bench/experiments/make_synthetic.sh                     (TRAIN=1500 TEST=300 were used)
#   bash bench/experiments/roofnet_with_synthetic.sh [STEPS]     (default 1000)
#
# Two fine-tunes of the first shipped roof network (bench/reproduce/03_roofnet_first.sh) with the same steps, batch, schedule, augmentation and seed,
# differing only in their data: the RoofGraphDataset's train split alone (runs/roofnet_ft_roofgraph), and
# that split with every building of the generated training set added (runs/roofnet_ft_synthetic). Both are
# then scored per roof type on the held-out generated set (bench/results/synthetic_roofs.py) and on the
# RoofGraphDataset's validation split (bench/results/roof_tables.py: label and automatic masks, both tables).
# Each stage resumes or is skipped when its output exists. PARALLEL=0 runs the two fine-tunes one after the
# other with all threads (the figures of the README ran side by side, the default).
set -euo pipefail
cd "$(dirname "$0")/../.."
STEPS="${1:-1000}"
DATA=data/roofgraph
SYN=data/synthetic_train_prepared
TEST=data/synthetic_test_prepared
INIT="${INIT:-runs/roofnet/roofnet.pt}"  # what bench/reproduce/03_roofnet_first.sh trains (and ships as the first default)
synthetic_fine_tune() {
  local out=runs/roofnet_ft_synthetic resume=()
  [ -f "$out/state.pt" ] && resume=(--resume)
  python3 -m engine train-roof --data "$DATA" --init "$INIT" --steps "$STEPS" --batch 16 --lr 5e-4 --seed 0 \
    --extra-data "$SYN" --out "$out" "${resume[@]}" > "$out.log" 2>&1
}
export INIT STEPS  # bench/experiments/roofgraph_only.sh trains and scores the twin with the same start and steps
mkdir -p runs
if [ "${PARALLEL:-1}" = 1 ]; then  # side by side, one torch thread each: the same machine share for both
  OMP_NUM_THREADS=1 bash bench/experiments/roofgraph_only.sh 0 & first=$!
  OMP_NUM_THREADS=1 synthetic_fine_tune & second=$!
  wait "$first" && wait "$second"
else
  bash bench/experiments/roofgraph_only.sh 0
  synthetic_fine_tune
fi
# The two scorings side by side (each is single-process; the twin's tables are made by bench/experiments/roofgraph_only.sh).
python3 -m bench.results.synthetic_roofs --data "$TEST" --source data/synthetic_test \
  --roofnet "$INIT" --label first_default \
  --roofnet runs/roofnet_ft_roofgraph/roofnet.pt --label roofgraph_only \
  --roofnet runs/roofnet_ft_synthetic/roofnet.pt --label with_synthetic --out runs/synthetic_roofs.json \
  > runs/synthetic_roofs.txt & scoring=($!)
tables=runs/roofnet_ft_synthetic/roof_tables
[ -f "$tables/metrics_network.json" ] || python3 -m bench.results.roof_tables --data "$DATA" --split val \
  --roof-checkpoint runs/roofnet_ft_synthetic/roofnet.pt --out "$tables" > "$tables.txt" 2>&1 &
scoring+=($!)
for pid in "${scoring[@]}"; do wait "$pid"; done
cat runs/synthetic_roofs.txt runs/roofnet_ft_roofgraph/roof_tables.txt runs/roofnet_ft_synthetic/roof_tables.txt
for masks in label network; do  # the RoofGraphDataset's validation split: does the generated data cost anything?
  echo "RoofGraphDataset val, $masks masks, the field alone: roofgraph_only (A) against with_synthetic (B)"
  python3 -m bench.results.compare_reports "runs/roofnet_ft_roofgraph/roof_tables/metrics_$masks.json" \
    "runs/roofnet_ft_synthetic/roof_tables/metrics_$masks.json" --row start
done
