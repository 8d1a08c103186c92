#!/usr/bin/env bash
# How much generated data, and when? One fine-tune of bench/experiments/roofnet_with_synthetic.sh's "with synthetic"
# with another mix (README, "Does the generated data teach?"), scored against its "roofgraph only".
#
#   bash bench/experiments/roofnet_synthetic_mix.sh NAME [train-roof options...]
#   OMP_NUM_THREADS=1 bash bench/experiments/roofnet_synthetic_mix.sh until70 --extra-until 0.7
#   OMP_NUM_THREADS=2 bash bench/experiments/roofnet_synthetic_mix.sh share15_until70_3000 \
#       --extra-data data/synthetic_train3_prepared --extra-share 0.15 --extra-until 0.7
#   (data/synthetic_train3: python -m aim2pc_addon.datagen --count 1500 --seed 3 --workers 2 --out data/synthetic_train3,
#    then python -m engine prepare --source data/synthetic_train3 --out data/synthetic_train3_prepared)
#
# The same start, steps (1,000), batch, learning rate, seed and data as that script's two fine-tunes (run it
# first); the options set the mix (--extra-share, --extra-until, --extra-height-weight, --extra-gradient-cap;
# the refuted runs' --extra-height-loss, --squared-match and --extra-mask-given are gone from train-roof). Writes
# runs/roofnet_mix_NAME, its validation tables (bench/results/roof_tables.py) and its per-type scores on the held-out
# generated set (bench/results/synthetic_roofs.py, paired against BASE below), then prints the paired
# differences on the validation split.
# GENERATED (default data/synthetic_train_prepared) is the prepared generated training set always mixed in,
# GENERATED_TEST (default data/synthetic_test) the generated test folder, prepared beside it as *_prepared:
#   GENERATED=data/courses/synthetic_train_prepared GENERATED_TEST=data/courses/synthetic_test \
#       OMP_NUM_THREADS=2 bash bench/experiments/roofnet_synthetic_mix.sh courses_share08 --extra-share 0.08 --extra-until 0.7
#   (data/courses: TRAIN=1500 bash bench/experiments/make_synthetic.sh data/courses, the generator with tile courses)
# SEED (default 0) is the fine-tune's seed and BASE (default runs/roofnet_ft_roofgraph) the RoofGraph-only
# fine-tune it is paired with: SEED=1 BASE=runs/roofnet_ft_roofgraph_seed1 (bench/experiments/roofnet_training_noise.sh).
# Neither is part of runs/roofnet_mix_NAME, whose finished stages are kept: let NAME name the seed (NAME_seed1).
# Each stage resumes or is skipped when its output exists.
set -euo pipefail
cd "$(dirname "$0")/../.."
NAME="$1"; shift
out="runs/roofnet_mix_$NAME"
INIT="${INIT:-runs/roofnet/roofnet.pt}"
BASE="${BASE:-runs/roofnet_ft_roofgraph}"
SEED="${SEED:-0}"
GENERATED="${GENERATED:-data/synthetic_train_prepared}"
GENERATED_TEST="${GENERATED_TEST:-data/synthetic_test}"
resume=(); [ -f "$out/state.pt" ] && resume=(--resume)
grep -qs "roof network written" "$out.log" || python3 -m engine train-roof --data data/roofgraph --init "$INIT" \
  --steps "${STEPS:-1000}" --batch 16 --lr 5e-4 --seed "$SEED" --extra-data "$GENERATED" "$@" \
  --out "$out" "${resume[@]}" > "$out.log" 2>&1
# The two scorings side by side (each is single-process).
[ -f "$out/roof_tables/metrics_network.json" ] || python3 -m bench.results.roof_tables --data data/roofgraph --split val \
  --roof-checkpoint "$out/roofnet.pt" --out "$out/roof_tables" > "$out/roof_tables.txt" 2>&1 &
tables=$!
[ -f "$out/synthetic_roofs.json" ] || python3 -m bench.results.synthetic_roofs --data "${GENERATED_TEST}_prepared" \
  --source "$GENERATED_TEST" --roofnet "$BASE/roofnet.pt" --label roofgraph_only --roofnet "$out/roofnet.pt" \
  --label "$NAME" --out "$out/synthetic_roofs.json" > "$out/synthetic_roofs.txt"
wait "$tables"
cat "$out/roof_tables.txt" "$out/synthetic_roofs.txt"
for masks in label network; do
  echo "RoofGraphDataset val, $masks masks, the field alone: roofgraph_only (A) against $NAME (B)"
  python3 -m bench.results.compare_reports "$BASE/roof_tables/metrics_$masks.json" "$out/roof_tables/metrics_$masks.json" --row start
done
