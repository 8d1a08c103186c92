#!/usr/bin/env bash
# Step 12 of the chain (bench/reproduce/README.md, issue #41): the shipped roof network fine-tuned on real houses
# cut as users cut them. --real-user-crops adds to step 9's real building crops every house of
# ../shared/realworld-train's training sources (never engine.data.realworld.HELD_OUT_SOURCES) in a window 1.6 to
# 2.6 times its side, centred and off-centre, RGB and 16-bit single band (engine.training.user_crops): 40 % of
# each batch's rows real buildings, 12.5 % crops with no building at the centre, the rest the dataset's own photos
# so that the validation split holds; every row with probability 0.3 through engine.data.degrade. One torch
# thread (the machine is shared). Judged by bench.results.real_crops and the imagery bench on its checkpoints,
# promoted by step 8. Resumable. OUT, INIT, STEPS and LR override the run's setting.
#   bash bench/reproduce/12_roofnet_user_crops.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
out=${OUT:-runs/roofnet_user_crops}
mkdir -p "$(dirname "$out")"
resume=(); [ -f "$out/state.pt" ] && resume=(--resume)
export OMP_NUM_THREADS=1 MKL_NUM_THREADS=1
grep -qs "roof network written" "$out.log" || python3 -m engine train-roof --data data/roofgraph \
  --init "${INIT:-engine/models/aim2pc/roofnet_default.pt}" --steps "${STEPS:-1500}" --batch 16 --lr "${LR:-3e-4}" \
  --real-data ../shared/realworld-train --real-user-crops --real-share 0.4 --negative-share 0.125 --degrade 0.3 \
  --validate-minutes 8 --checkpoint-minutes 4 --out "$out" "${resume[@]}" 2>&1 | tee -a "$out.log"
