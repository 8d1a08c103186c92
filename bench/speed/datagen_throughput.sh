#!/usr/bin/env bash
# Buildings per minute of the generator with 1 and with 2 workers, at its defaults (GSD 0.05 to 0.5 m/px,
# 16 Cycles samples, 10,000 points), each run into a fresh folder under OUT (default /tmp/aim2pc_throughput).
#
#   bash bench/speed/datagen_throughput.sh [COUNT_ONE_WORKER] [COUNT_TWO_WORKERS] [OUT]     (default 8 and 8)
# CPU seconds per building (summed over a worker's threads) do not depend on what else the machine runs.
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT="${3:-/tmp/aim2pc_throughput}"
for WORKERS in 1 2; do
    COUNT="${1:-8}"
    [ "$WORKERS" = 2 ] && COUNT="${2:-8}"
    rm -rf "$OUT/workers$WORKERS"
    python3 -m aim2pc_addon.datagen --count "$COUNT" --seed "$((10 + WORKERS))" --workers "$WORKERS" \
        --out "$OUT/workers$WORKERS" 2>/dev/null || true
    python3 -c "import json, sys; s = json.load(open(sys.argv[1])); print(f\"{sys.argv[2]} worker(s): {s['generated']} buildings ({s['failed']} failed) in {s['seconds']:.0f} s, {s['buildings_per_minute']:.2f} per minute ({s['threads']} Cycles thread(s) each), {s['cpu_seconds_per_building']} CPU s per building\")" \
        "$OUT/workers$WORKERS/summary.json" "$WORKERS"
done
