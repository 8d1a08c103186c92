#!/usr/bin/env bash
# The usefulness comparison of the generated data (README, "Does the generated data teach?"), from a bare
# checkout: every input it needs, the RoofGraph-only fine-tune and one mix for each seed, and the seeds pooled.
#
#   SEEDS="0 1" GENERATED=data/mix/train_prepared GENERATED_TEST=data/mix/synthetic_test \
#       bash bench/experiments/usefulness.sh NAME [--extra-data DIR ...] [train-roof mixing options ...]
#
# 1. The first roof network (runs/roofnet/roofnet.pt), where both fine-tunes start: restored from the commit
#    that shipped it (what bench/reproduce/03_roofnet_first.sh trains, 123 CPU minutes, kept in git since), not retrained.
# 2. The RoofGraphDataset prepared in data/roofgraph (14 minutes here).
# 3. GENERATED_TEST (default data/synthetic_test) generated with seed 2, 300 buildings, and prepared.
#    The generated training set GENERATED (default data/synthetic_train_prepared) and any --extra-data folders
#    are taken as they are, prepared (bench/experiments/make_synthetic.sh makes them).
# 4. For each seed S of SEEDS: the RoofGraph-only fine-tune runs/roofnet_ft_roofgraph (seed 0) or
#    runs/roofnet_ft_roofgraph_seedS with its validation tables (bench/experiments/roofgraph_only.sh), and the mix
#    runs/roofnet_mix_NAME (seed 0) or runs/roofnet_mix_NAME_seedS (bench/experiments/roofnet_synthetic_mix.sh, the
#    OPTIONS given), the seeds' runs side by side on one torch thread each.
# 5. bench/experiments/pool_seeds.py over the seeds' pairs.
# Every stage resumes or is skipped when its output exists; a fine-tune counts as done when its log says
# "roof network written", which train-roof prints only for a finished run.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ $# -lt 1 ]; then
  echo "usage: [SEEDS=\"0 1\"] [GENERATED=DIR] [GENERATED_TEST=DIR] bash bench/experiments/usefulness.sh NAME [train-roof options]" >&2
  exit 2
fi
NAME="$1"; shift
SEEDS="${SEEDS:-0 1}"
GENERATED="${GENERATED:-data/synthetic_train_prepared}"
GENERATED_TEST="${GENERATED_TEST:-data/synthetic_test}"
export INIT=runs/roofnet/roofnet.pt STEPS=1000  # both arms: the mix script reads them too
if [ ! -f "$GENERATED/summary.json" ]; then
  echo "error: GENERATED=$GENERATED is not a prepared generated set: make one with bench/experiments/make_synthetic.sh" >&2
  exit 2
fi
FIRST_ROOFNET_COMMIT=15ea387  # "Shipped roof network (4,000 steps ...)": bench/reproduce/03_roofnet_first.sh's output
mkdir -p runs
if [ ! -f "$INIT" ]; then
  mkdir -p "$(dirname "$INIT")"
  git show "$FIRST_ROOFNET_COMMIT:engine/models/roofnet_default.pt" > "$INIT.part"
  mv "$INIT.part" "$INIT"
fi
[ -f data/roofgraph/summary.json ] || python3 -m engine prepare --source ../shared/datasets/RoofGraphDataset \
  --out data/roofgraph --workers 2
if [ ! -f "${GENERATED_TEST}_prepared/summary.json" ]; then
  python3 -m aim2pc_addon.datagen --count 300 --seed 2 --workers 2 --points 10000 --out "$GENERATED_TEST"
  python3 -m engine prepare --source "$GENERATED_TEST" --out "${GENERATED_TEST}_prepared" --points 10000 --workers 2
fi

suffix() { [ "$1" = 0 ] && echo "" || echo "_seed$1"; }
trap 'kill $(jobs -p) 2>/dev/null || true' EXIT  # a failed or interrupted stage takes its side-by-side twin with it
wait_all() {  # every job, so that none is left running when one fails
  local failed=0 pid
  for pid in "$@"; do wait "$pid" || failed=1; done
  return "$failed"
}
pids=()
for seed in $SEEDS; do OMP_NUM_THREADS=1 bash bench/experiments/roofgraph_only.sh "$seed" & pids+=($!); done
wait_all "${pids[@]}"
pids=()
for seed in $SEEDS; do
  SEED="$seed" BASE="runs/roofnet_ft_roofgraph$(suffix "$seed")" GENERATED="$GENERATED" GENERATED_TEST="$GENERATED_TEST" \
    OMP_NUM_THREADS=1 bash bench/experiments/roofnet_synthetic_mix.sh "$NAME$(suffix "$seed")" "$@" \
    > "runs/roofnet_mix_$NAME$(suffix "$seed").out" 2>&1 & pids+=($!)
done
wait_all "${pids[@]}"
pairs=()
for seed in $SEEDS; do
  pairs+=(--pair "runs/roofnet_ft_roofgraph$(suffix "$seed")" "runs/roofnet_mix_$NAME$(suffix "$seed")")
done
python3 -m bench.experiments.pool_seeds "${pairs[@]}"
