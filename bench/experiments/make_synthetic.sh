#!/usr/bin/env bash
# The synthetic training set and the held-out synthetic test set, generated and prepared.
#
#   bash bench/experiments/make_synthetic.sh [DATA_DIR]        (default data/)
#   TRAIN=3000 TEST=300 WORKERS=2 bash bench/experiments/make_synthetic.sh
#   TRAIN=600 TEST=150 TRAIN_SEED=21 TEST_SEED=22 bash bench/experiments/make_synthetic.sh data/height
#
# The two sets come from different run seeds (default train 1, test 2), so they share no building and no
# name (synK_* for seed K). Both draw from the generator's full variety: every roof type (flat, shed, pyramid,
# mansard, gable, hip), every footprint, eaves of 3 to 20 m, pitches of 15 to 45 degrees, GSDs of 0.05 to
# 0.5 m/px, sun and surroundings. Re-running resumes both generation and preparation.
# Cost measured here: see README, "Generating training data in Blender" (buildings per minute).
set -euo pipefail
cd "$(dirname "$0")/../.."
DATA="${1:-data}"
TRAIN="${TRAIN:-3000}"
TEST="${TEST:-300}"
WORKERS="${WORKERS:-2}"
POINTS="${POINTS:-10000}"
TRAIN_SEED="${TRAIN_SEED:-1}"
TEST_SEED="${TEST_SEED:-2}"

python3 -m aim2pc_addon.datagen --count "$TEST" --seed "$TEST_SEED" --workers "$WORKERS" --points "$POINTS" --out "$DATA/synthetic_test"
python3 -m aim2pc_addon.datagen --count "$TRAIN" --seed "$TRAIN_SEED" --workers "$WORKERS" --points "$POINTS" --out "$DATA/synthetic_train"
python3 -m engine prepare --source "$DATA/synthetic_test" --out "$DATA/synthetic_test_prepared" --points "$POINTS" --workers "$WORKERS"
python3 -m engine prepare --source "$DATA/synthetic_train" --out "$DATA/synthetic_train_prepared" --points "$POINTS" --workers "$WORKERS"
# Per roof type of the test set (meta/NAME.json holds roof, heights in metres, GSD and sun):
python3 - "$DATA/synthetic_test" <<'PY'
import collections, json, pathlib, sys
roofs = collections.Counter(json.loads(p.read_text())["roof"] for p in pathlib.Path(sys.argv[1], "meta").glob("*.json"))
print("held-out synthetic test set:", dict(sorted(roofs.items())))
PY
