#!/usr/bin/env bash
# The extension's bundled wheels (every engine package but torch) for the four platforms Blender's
# extension builder splits into, downloaded into wheels/ (ignored by git), and the manifest's list:
#
#   tools/fetch_wheels.sh            # wheels/*.whl and wheels/manifest_wheels.toml
#   tools/fetch_wheels.sh --check    # only check every platform has a wheel of every pin (nothing kept)
#
# Then the release build (docs/addon.md, "Release build"): paste wheels/manifest_wheels.toml into
# blender_manifest.toml and run the builder with --split-platforms. The pins are the newest releases with a
# wheel for each platform that Blender 4.2 runs on with its numpy 1.26: Linux x86_64, Windows x64, macOS 12+
# on arm64 and x86_64 (rasterio 1.4.2+ and pyproj 3.7 need macOS 14 on arm64; SciPy 1.14 too).
set -euo pipefail
cd "$(dirname "$0")/.."
PINS=(opencv-python-headless==4.10.0.84 plyfile==1.1 scipy==1.13.1 trimesh==4.5.3 tqdm==4.67.1
      rasterio==1.4.1 shapely==2.0.6 pyproj==3.6.1 laspy==2.5.4 mapbox-earcut==1.0.3)
PLATFORMS=("manylinux_2_28_x86_64 manylinux2014_x86_64" "win_amd64" "macosx_12_0_arm64" "macosx_12_0_x86_64")
out=wheels
[[ "${1:-}" == "--check" ]] && out=$(mktemp -d)
mkdir -p "$out"
status=0
for platform in "${PLATFORMS[@]}"; do
  flags=(); for tag in $platform; do flags+=(--platform "$tag"); done
  for pin in "${PINS[@]}"; do
    if ! pip download -q --only-binary :all: "${flags[@]}" --python-version 3.11 --no-deps -d "$out" "$pin"; then
      echo "no wheel of $pin for ${platform%% *}" >&2; status=1
    fi
  done
done
if [[ "${1:-}" == "--check" ]]; then rm -rf "$out"; exit $status; fi
{ echo "wheels = ["; for wheel in "$out"/*.whl; do echo "  \"./wheels/$(basename "$wheel")\","; done; echo "]"; } \
  > "$out/manifest_wheels.toml"
du -sh "$out"
exit $status
