"""The roof's rise read from its shading (engine.heights.rise) against the generator's, per roof type and sky share.

    python -m bench.experiments.roof_rise --generated data/heights_dev [--cache runs/roof_rise_dev.pkl] \\
        [--sky 0.1 0.15 0.2 0.25 0.3 0.35]

Per generated nadir building: the roof network's reading of its crop framed as batch frames it
(``engine.heights.rise.roof_fields``, cached), then ``read_rise`` under the true sun with each sky share asked.
Printed: the rise RMSE and median error (metres) of the default rule (30 degrees, at most 5 m) and of the
reading, and the pitch's RMSE and bias (degrees), per roof type and for the pitched ones (gable, hip, pyramid)
together. The generator's pitch of a flat roof means nothing; a mansard's is its upper slope's.
"""
from __future__ import annotations

import argparse
import json
import math
import pickle
from pathlib import Path

import numpy as np

PITCHED = ("gable", "hip", "pyramid")


def network_fields(folder: Path) -> list:
    from bench.results.heights import read_building
    from engine.heights.rule import roof_half_span
    from engine.heights.rise import roof_fields
    from engine.nets.checkpoints import load_roofnet

    roofnet = load_roofnet()
    rows = []
    for path in sorted(folder.glob("meta/*.json")):
        meta = json.loads(path.read_text())
        if meta.get("off_nadir_deg", 0.0) == 0.0:
            rgb, mask = read_building(folder, meta)
            rows.append((meta, roof_fields(rgb, mask, meta["gsd_m"], roofnet), roof_half_span(mask, meta["gsd_m"])))
    return rows


def rmse(values) -> float:
    return math.sqrt((np.asarray(values) ** 2).mean()) if len(values) else float("nan")


def main(argv=None) -> int:
    from engine.heights.rule import default_roof_rise
    from engine.heights.shadows import Sun
    from engine.heights.rise import SKY_SHARE, read_rise

    parser = argparse.ArgumentParser(prog="python -m bench.experiments.roof_rise", description=__doc__.splitlines()[0])
    parser.add_argument("--generated", type=Path, required=True)
    parser.add_argument("--cache", type=Path, help="the network's fields kept here (pickle), read again if there")
    parser.add_argument("--sky", type=float, nargs="+", default=[SKY_SHARE])
    args = parser.parse_args(argv)
    if args.cache and args.cache.exists():
        rows = pickle.loads(args.cache.read_bytes())
    else:
        rows = network_fields(args.generated)
        if args.cache:
            args.cache.parent.mkdir(parents=True, exist_ok=True)
            args.cache.write_bytes(pickle.dumps(rows))
    for sky in args.sky:
        groups = {}
        for meta, fields, half_span in rows:
            reading = read_rise(fields, Sun(meta["sun_azimuth_deg"], meta["sun_elevation_deg"]), sky)
            row = {"rise": meta["levels"]["top_m"] - meta["levels"]["eave_m"], "pitch": meta["pitch_deg"],
                   "read": reading, "default": default_roof_rise(half_span)}
            for group in {meta["roof"], "all", "pitched" if meta["roof"] in PITCHED else None} - {None}:
                groups.setdefault(group, []).append(row)
        print(f"sky share {sky:g}")
        for group, members in sorted(groups.items()):
            read = [row for row in members if row["read"].reason is None]
            default = [row["default"] - row["rise"] for row in members]
            rise = [row["read"].rise_m - row["rise"] for row in read]
            pitch = np.array([row["read"].pitch_deg - row["pitch"] for row in read])
            print(f"  {group:8s} n {len(members):3d} read {len(read):3d}  rise RMSE: default {rmse(default):5.2f}, "
                  f"read {rmse(rise):5.2f} (median |e| {np.median(np.abs(rise)) if rise else float('nan'):4.2f})  "
                  f"pitch RMSE {rmse(pitch):5.1f} bias {pitch.mean() if len(pitch) else float('nan'):+5.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
