#!/usr/bin/env bash
# The lean-reading fixture: ten generated buildings seen by one tilted camera (15 degrees off nadir, from
# azimuth 230) and orthorectified, under one sun (azimuth 137, elevation 35 degrees), at 0.3 to 0.5 m/px,
# each crop grown to hold its whole shadow; their views, footprints (outlines seen straight down) and the
# truth of their meta (tests/test_lean.py). About a minute of Cycles.
#
#   bash tests/data/lean_block/make.sh
set -euo pipefail
cd "$(dirname "$0")/../../.."
OUT="$(mktemp -d)"
python3 -m aim2pc_addon.datagen --count 10 --seed 49 --workers 1 --points 16 --samples 8 --gsd 0.3 0.5 --eave 3 10 \
  --sun-azimuth 137 --sun-elevation 35 --off-nadir 15 15 --off-nadir-azimuth 230 --orthorectify --whole-shadow \
  --out "$OUT"
python3 tests/data/copy_fixture.py "$OUT" tests/data/lean_block footprints off_nadir_deg \
  off_nadir_azimuth_deg lean_per_m
rm -rf "$OUT"
