#!/usr/bin/env bash
# Does the generated data teach the roof network? (README, "Does the generated data teach?")
#
#   bash bench/make_synthetic.sh                     (TRAIN=2000 TEST=300 were used)
#   bash bench/roofnet_with_synthetic.sh [STEPS]     (default 1200)
#
# Two fine-tunes of the shipped roof network with the same steps, batch, schedule, augmentation and seed,
# differing only in their data: the RoofGraphDataset's train split alone (runs/roofnet_ft_roofgraph), and
# that split with every building of the generated training set added (runs/roofnet_ft_synthetic). Both are
# then scored per roof type on the held-out generated set (bench/synthetic_roofs.py) and on the
# RoofGraphDataset's validation split (engine evaluate, label and automatic masks, the field alone).
# Each stage resumes or is skipped when its output exists.
set -euo pipefail
cd "$(dirname "$0")/.."
STEPS="${1:-1200}"
DATA=data/roofgraph
SYN=data/synthetic_train_prepared
TEST=data/synthetic_test_prepared
common=(--data "$DATA" --init engine/models/roofnet_default.pt --steps "$STEPS" --batch 16 --lr 5e-4 --seed 0)
for run in roofgraph synthetic; do
  out="runs/roofnet_ft_$run"
  extra=()
  [ "$run" = synthetic ] && extra=(--extra-data "$SYN")
  resume=()
  [ -f "$out/state.pt" ] && resume=(--resume)
  python3 -m engine train-roof "${common[@]}" "${extra[@]}" --out "$out" "${resume[@]}"
done
python3 bench/synthetic_roofs.py --data "$TEST" --source data/synthetic_test \
  --roofnet engine/models/roofnet_default.pt --label shipped \
  --roofnet runs/roofnet_ft_roofgraph/roofnet.pt --label roofgraph_only \
  --roofnet runs/roofnet_ft_synthetic/roofnet.pt --label with_synthetic --out runs/synthetic_roofs.json
for run in roofgraph synthetic; do
  for masks in label network; do
    report="runs/roofnet_ft_$run/val_$masks.json"
    [ -f "$report" ] || python3 -m engine evaluate --data "$DATA" --split val --steps 0 --masks "$masks" \
      --roof-checkpoint "runs/roofnet_ft_$run/roofnet.pt" --out "$report"
  done
done
python3 - <<'PY'
import json
for run in ("roofgraph", "synthetic"):
    for masks in ("label", "network"):
        r = json.load(open(f"runs/roofnet_ft_{run}/val_{masks}.json"))
        s = r["start"]
        iou = r.get("mask_iou", {})
        print(f"{run:9s} {masks:7s} field alone F@0.001 {s['f_0.001']:.3f} CD {s['cd'] * 1e3:.3f} "
              f"F@0.02 {s['f_0.02']:.3f}", f"mask IoU mean {iou['mean']:.3f} p10 {iou['p10']:.3f}" if iou else "")
PY
