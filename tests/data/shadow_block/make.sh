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
python3 - "$OUT" tests/data/shadow_block <<'PY'
import json, pathlib, shutil, sys
source, target = map(pathlib.Path, sys.argv[1:])
truth = {}
for meta in sorted(source.glob("meta/*.json")):
    m = json.loads(meta.read_text())
    name = m["name"]
    shutil.copy(source / "dt_roof_image" / f"{name}.jpg", target / f"{name}.jpg")
    shutil.copy(source / "masks" / f"{name}.png", target / f"{name}_mask.png")
    truth[name] = {key: m[key] for key in ("roof", "gsd_m", "sun_azimuth_deg", "sun_elevation_deg")}
    truth[name].update(eave_m=m["levels"]["eave_m"], top_m=m["levels"]["top_m"])
(target / "truth.json").write_text(json.dumps(truth, indent=1) + "\n")
PY
rm -rf "$OUT"
