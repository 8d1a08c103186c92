#!/usr/bin/env bash
# Do the shadows of the generated views teach absolute height? (README, "Does the generated data teach?")
#
#   bash bench/experiments/height_from_shadows.sh    (TRAIN=600 TEST=150 WORKERS=2; 50 min generation, 35 min training here)
#
# A training set (run seed 21) and a held-out set (seed 22) of the generator's full variety in data/height
# (bench/experiments/make_synthetic.sh), then bench/experiments/height_from_shadows.py's two readers trained and scored
# (runs/height_from_shadows). Every step resumes or reuses what a finished one left.
set -euo pipefail
cd "$(dirname "$0")/../.."
WORKERS="${WORKERS:-2}"
TRAIN="${TRAIN:-600}" TEST="${TEST:-150}" TRAIN_SEED=21 TEST_SEED=22 WORKERS="$WORKERS" \
  bash bench/experiments/make_synthetic.sh data/height
OMP_NUM_THREADS="$WORKERS" python3 -m bench.experiments.height_from_shadows \
  --train data/height/synthetic_train_prepared --train-source data/height/synthetic_train \
  --test data/height/synthetic_test_prepared --test-source data/height/synthetic_test --out runs/height_from_shadows
