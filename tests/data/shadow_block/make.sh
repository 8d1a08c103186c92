#!/usr/bin/env bash
# The shadow-reading fixture: ten generated buildings under one sun (azimuth 137, elevation 35 degrees) at
# 0.3 to 0.5 m/px, each crop grown to hold its whole shadow; their views, masks and the truth of their meta
# (tests/test_shadows.py). About 40 s of Cycles on one core.
#
#   bash tests/data/shadow_block/make.sh
set -euo pipefail
cd "$(dirname "$0")/../../.."
OUT="$(mktemp -d)"
python3 -m aim2pc_addon.datagen --count 10 --seed 44 --workers 1 --points 16 --samples 8 --gsd 0.3 0.5 --eave 3 10 \
  --sun-azimuth 137 --sun-elevation 35 --whole-shadow --out "$OUT"
python3 tests/data/copy_fixture.py "$OUT" tests/data/shadow_block masks
rm -rf "$OUT"
