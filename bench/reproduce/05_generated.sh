#!/usr/bin/env bash
# Step 5 of the chain (bench/reproduce/README.md): the 750 generated buildings the shipped roof network was
# fine-tuned with, made in Blender and prepared: 600 of run seed 21 (data/height/synthetic_train) and 150 of
# run seed 22 (data/height/synthetic_test), both used for training in step 6 (they were made as the training
# and held-out sets of bench/experiments/height_from_shadows.sh; 50 min generation at 2 workers here).
# Resumes both generation and preparation (bench/experiments/make_synthetic.sh).
#   bash bench/reproduce/05_generated.sh       (WORKERS=2)
set -euo pipefail
cd "$(dirname "$0")/../.."
TRAIN=600 TEST=150 TRAIN_SEED=21 TEST_SEED=22 WORKERS="${WORKERS:-2}" bash bench/experiments/make_synthetic.sh data/height
