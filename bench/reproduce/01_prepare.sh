#!/usr/bin/env bash
# Step 1 of the chain (bench/reproduce/README.md): the RoofGraphDataset prepared into data/roofgraph
# (layout version 2, the dense roof targets included; 175 s to 14 min here, by how busy the machine was).
#   bash bench/reproduce/01_prepare.sh [SOURCE] [DATA]     (default ../shared/datasets/RoofGraphDataset, data/roofgraph)
# Skipped when DATA holds a finished preparation (its summary.json).
set -euo pipefail
cd "$(dirname "$0")/../.."
source="${1:-../shared/datasets/RoofGraphDataset}"
data="${2:-data/roofgraph}"
[ -f "$data/summary.json" ] || python3 -m engine prepare --source "$source" --out "$data" --workers 2
