#!/usr/bin/env bash
# The README's first command: install the engine's requirements, then reconstruct the bundled
# example with the bundled default model into examples/l_house.ply (building frame, source pixels).
set -euo pipefail
cd "$(dirname "$0")/.."
python3 -m pip install --quiet --disable-pip-version-check -r requirements.txt
python3 -m engine reconstruct examples/l_house.jpg --mask examples/l_house_mask.png --out examples/l_house.ply "$@"
