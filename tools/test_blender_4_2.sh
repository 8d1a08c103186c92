#!/usr/bin/env bash
# The Blender-driving tests (pytest -m blender: the extension's build, install and operators, the
# generator's renders, the exports imported into Blender) under Blender 4.2 LTS, the manifest's oldest
# version: a venv over this Python's packages with the bpy 4.2.0 module in place of 5.0.1 (a 520 MB
# download once). CI runs them under 5.0.1.
#   bash tools/test_blender_4_2.sh [VENV]      (default: /tmp/aim2pc-bpy42)
set -euo pipefail
cd "$(dirname "$0")/.."
venv=${1:-/tmp/aim2pc-bpy42}
[ -x "$venv/bin/python" ] || python3 -m venv --system-site-packages "$venv"
"$venv/bin/python" -c "import bpy, sys; sys.exit(bpy.app.version[:2] != (4, 2))" 2>/dev/null \
  || "$venv/bin/pip" install --quiet --disable-pip-version-check --no-deps bpy==4.2.0
"$venv/bin/python" -m pytest -q -m blender tests
