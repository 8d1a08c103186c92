#!/usr/bin/env bash
# Step 9 of the chain (bench/reproduce/README.md): the roof network for the imagery users bring. The shipped
# network of step 6 fine-tuned 3,000 steps at batch 16, peak rate 1e-3, with the real tiles of
# ../shared/realworld-train (every source but engine.data.realworld.HELD_OUT_SOURCES): 35 % of each batch's rows
# their buildings (framed as the dataset frames its own, and again with a wider context), 12.5 % crops with no
# building at the centre (of those tiles, and noise, flat colours, grass, roads, water), and every row with
# probability 0.5 through engine.data.degrade's sensor chain (coarser GSD, grey, 16-bit, JPEG, haze, colour
# cast). Its learning curve (metrics.jsonl) reads the held-out sources' mask IoU and refusals. Step 8 judges it.
# Resumable. OUT, STEPS, LR, REAL_SHARE and NEGATIVE_SHARE override the run's setting (defaults: the one above).
#   bash bench/reproduce/09_roofnet_real.sh     (INIT=engine/models/roofnet_default.pt as of de7d409)
set -euo pipefail
cd "$(dirname "$0")/../.."
out=${OUT:-runs/roofnet_real}
resume=(); [ -f "$out/state.pt" ] && resume=(--resume)
grep -qs "roof network written" "$out.log" || python3 -m engine train-roof --data data/roofgraph \
  --init "${INIT:-runs/roofnet_mix_gcap1_rise_share16_until50_750/roofnet.pt}" --steps "${STEPS:-3000}" --batch 16 \
  --lr "${LR:-1e-3}" --real-data ../shared/realworld-train --real-share "${REAL_SHARE:-0.35}" \
  --negative-share "${NEGATIVE_SHARE:-0.125}" --degrade 0.5 \
  --validate-minutes 12 --out "$out" "${resume[@]}" 2>&1 | tee "$out.log"
