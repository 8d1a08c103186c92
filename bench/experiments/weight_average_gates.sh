#!/usr/bin/env bash
# A fine-tune of a roof network averaged with it at each share (step 10 of bench/reproduce), through the gates
# that decide what ships: the imagery issue's segmentation tests on the bundled example (tests/test_imagery.py:
# segment --gsd at 0.1 m/px and zoomed out 3x within IoU 0.9, a JPEG 30 copy), then step 8 on the validation
# split (no figure worse beyond noise; skipped where the tests fail: it could not ship), then for the record
# the imagery bench and the real single-house crops (bench.results.real_crops; docs/results.md, "Weight
# averages"). Writes RUN_average_S/ with each step's log.
#   BASE=runs/roofnet_de7d409.pt bash bench/experiments/weight_average_gates.sh runs/roofnet_real_strong 0.5 0.25
# BASE: the network the run was fine-tuned from (default the shipped one); step 8 compares with the shipped one.
set -euo pipefail
cd "$(dirname "$0")/../.."
run=$1; shift
base=${BASE:-engine/models/aim2pc/roofnet_default.pt}
for share in "$@"; do
  out="${run}_average_${share}"
  python3 -m bench.reproduce.10_weight_average --base "$base" --fine-tuned "$run/roofnet.pt" --share "$share" \
    --out "$out/roofnet.pt"
  if AIM2PC_ROOF_CHECKPOINT="$out/roofnet.pt" python3 -m pytest -q tests/test_imagery.py -k "zooms or jpeg" \
      > "$out/tests.log" 2>&1; then
    python3 -m bench.reproduce.08_promote --candidate "$out/roofnet.pt" --kind roofnet > "$out/promote.log" 2>&1 \
      || true  # refused: benched all the same, for the record
  fi
  python3 -m bench.robustness.imagery --data data/roofgraph --roof-checkpoint "$out/roofnet.pt" --out "$out/imagery" \
    > "$out/imagery.log" 2>&1
  python3 -m bench.results.real_crops --roof-checkpoint "$out/roofnet.pt" --out "$out/real_crops" > "$out/real_crops.log" 2>&1
  echo "share $share: tests $(tail -1 "$out/tests.log"); step 8: $(tail -1 "$out/promote.log" 2>/dev/null || echo skipped)"
done
