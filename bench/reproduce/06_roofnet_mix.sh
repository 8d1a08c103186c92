#!/usr/bin/env bash
# Step 6 of the chain (bench/reproduce/README.md): the shipped roof network (de7d409), the
# gcap1_rise_share16_until50_750 mix of seed 0: step 3's network fine-tuned 1,000 steps at batch 16, peak rate
# 5e-4, with step 5's 750 generated buildings in 16 % of each batch's rows for the first half of the steps,
# their height error weighted by each roof's rise and their gradient capped at the dataset rows'
# (88.1 CPU minutes on one thread, beside its seed-1 twin). The same command as
# bench/experiments/usefulness.sh's mix, so it writes the same run folder. Resumable.
#   bash bench/reproduce/06_roofnet_mix.sh     (INIT=runs/roofnet/roofnet.pt SEED=0)
set -euo pipefail
cd "$(dirname "$0")/../.."
out=runs/roofnet_mix_gcap1_rise_share16_until50_750
[ "${SEED:-0}" = 0 ] || out="${out}_seed$SEED"
resume=(); [ -f "$out/state.pt" ] && resume=(--resume)
grep -qs "roof network written" "$out.log" || python3 -m engine train-roof --data data/roofgraph \
  --init "${INIT:-runs/roofnet/roofnet.pt}" --steps 1000 --batch 16 --lr 5e-4 --seed "${SEED:-0}" \
  --extra-data data/height/synthetic_train_prepared --extra-data data/height/synthetic_test_prepared \
  --extra-share 0.16 --extra-until 0.5 --extra-height-weight rise --extra-gradient-cap 1 \
  --out "$out" "${resume[@]}" 2>&1 | tee "$out.log"
