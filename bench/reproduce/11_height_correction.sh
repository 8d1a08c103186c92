#!/usr/bin/env bash
# Step 11: the shadow reader's learned correction (engine/models/aim2pc/height_correction.pt). Generates the training
# sets (900 buildings each, run seeds 51, 52 and 53) and the held-out set it is measured on (300, seed 43) where
# absent (a re-run resumes them), then
# trains the MLP ensemble, chosen on a fifth of the training set, and writes it with its sha256 in the pipeline's
# model_index.json (docs/models.md).
set -euo pipefail
cd "$(dirname "$0")/../.."
OPTIONS=(--workers 2 --threads 1 --points 200 --samples 8 --whole-shadow)
python -m aim2pc_addon.datagen --count 900 --seed 51 "${OPTIONS[@]}" --out data/heights_train
python -m aim2pc_addon.datagen --count 900 --seed 52 "${OPTIONS[@]}" --out data/heights_train2
python -m aim2pc_addon.datagen --count 900 --seed 53 "${OPTIONS[@]}" --out data/heights_train3
python -m aim2pc_addon.datagen --count 300 --seed 43 "${OPTIONS[@]}" --out data/heights_heldout
python -m bench.experiments.height_correction --train data/heights_train data/heights_train2 data/heights_train3 --test data/heights_heldout \
    --out runs/height_correction --write engine/models/aim2pc/height_correction.pt
