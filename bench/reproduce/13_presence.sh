#!/usr/bin/env bash
# Step 13 of the chain (bench/reproduce/README.md, issue #39): the shipped roof network given its presence head
# (engine.training.presence), trained apart on the frozen network so that its mask and roof are unchanged, and
# its operating point chosen on the validation split and the held-out sources of ../shared/realworld-train.
# Writes runs/presence/roofnet.pt and its figures in runs/presence.log; shipped by copying it into
# engine/models/aim2pc/roofnet_default.pt and recording its hash (engine.nets.checkpoints.record_file).
#   bash bench/reproduce/13_presence.sh            (OUT=runs/presence, ROOFNET= the network to give a head)
set -euo pipefail
cd "$(dirname "$0")/../.."
out=${OUT:-runs/presence}
mkdir -p "$(dirname "$out")"
roofnet=(); [ -n "${ROOFNET:-}" ] && roofnet=(--roof-checkpoint "$ROOFNET")
python3 -m engine train-presence --data data/roofgraph --real-data ../shared/realworld-train --out "$out" \
  "${roofnet[@]}" 2>&1 | tee "$out.log"
