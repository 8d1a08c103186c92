#!/usr/bin/env bash
# Train the shipped roof network (README, "Reading the roof from the image"): about 65 minutes on 2 CPU cores.
# Re-running it resumes the run in runs/roofnet; the learning curve is in runs/roofnet/metrics.jsonl.
set -euo pipefail
cd "$(dirname "$0")/../.."
DATA=${DATA:-data/roofgraph}
RUN=${RUN:-runs/roofnet}
resume=()
[ -f "$RUN/state.pt" ] && resume=(--resume)
python3 -m engine train-roof --data "$DATA" --out "$RUN" --steps 4000 --batch 16 "${resume[@]}" "$@"
mkdir -p engine/models
cp "$RUN/roofnet.pt" engine/models/roofnet_default.pt
