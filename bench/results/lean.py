"""Heights from the lean of an off-nadir orthophoto, against the truth, beside the shadow and the default.

    python -m aim2pc_addon.datagen --count 120 --seed 48 --workers 2 --threads 1 --points 200 --samples 8 \\
        --off-nadir 25 --orthorectify --whole-shadow --out data/lean_heldout
    python -m bench.results.lean --generated data/lean_heldout [--limit N] [--json OUT.json]

Each building of an orthorectified generator folder (``footprints/NAME.png``: its outline seen straight
down, what a footprint layer gives; ``meta``: its eave and top, the sun and ``lean_per_m``) is read with its
true sun and view: per roof type, GSD band and tilt band, eave and top RMSE and bias (metres) of the default
rule, the shadow alone, the shadow read past the leaning roof (``read_shadow``'s ``lean_m``, the lean
read), the lean alone (its top: the eave plus the default rise) and both combined
(``engine.heights.lean.combine_cues``, with the shadow read past the roof), each over the buildings it read
(n); the shadow rule is the shadow alone where read, else the default (what ``batch`` did before it read
leans), the image rule the combination where a cue was read, else the default, and "rule, corrected" the
same with the shadow's reading moved by the learned correction (``engine.heights.correction``, trained on
nadir views), as ``batch`` does by default. Tilts under ``NADIR_DEG`` are
counted apart: there a lean of a pixel is metres of height.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import cv2
import numpy as np

GSD_BANDS = ((0.05, 0.1), (0.1, 0.2), (0.2, 0.5))
TILT_BANDS = ((0.0, 5.0), (5.0, 15.0), (15.0, 30.0))


def rows_of(folder: Path, limit: int | None = None) -> list[dict]:
    from engine.heights.rule import building_heights, roof_half_span
    from engine.heights.lean import View, combine_cues, lean_eave, read_lean
    from engine.heights.correction import HeightCorrection
    from engine.nets.checkpoints import load_roofnet
    from engine.heights.shadows import Sun, read_shadow

    correction, roofnet = HeightCorrection(), load_roofnet()
    rows = []
    started = time.monotonic()
    for path in sorted(folder.glob("meta/*.json"))[:limit]:
        meta = json.loads(path.read_text())
        name, gsd = meta["name"], meta["gsd_m"]
        rgb = cv2.cvtColor(cv2.imread(str(folder / "dt_roof_image" / f"{name}.jpg")), cv2.COLOR_BGR2RGB)
        footprint = cv2.imread(str(folder / "footprints" / f"{name}.png"), cv2.IMREAD_GRAYSCALE) > 127
        half_span = roof_half_span(footprint, gsd)
        sun = Sun(meta["sun_azimuth_deg"], meta["sun_elevation_deg"])
        shadow = read_shadow(rgb, footprint, gsd, sun)
        view = View(meta["off_nadir_azimuth_deg"], meta["off_nadir_deg"])
        reading = read_lean(rgb, footprint, gsd, view)
        lean = lean_eave(reading, view)
        leaning = read_shadow(rgb, footprint, gsd, sun, lean_m=reading.offset_m)  # past the leaning roof
        both = combine_cues(leaning, lean, half_span)
        learned = combine_cues(correction.apply(leaning, rgb, footprint, gsd, sun, roofnet,
                                                    lean_m=reading.offset_m), lean, half_span)
        default = building_heights(half_span)
        lean_only = combine_cues(None, lean, half_span)
        rows.append({"name": name, "roof": meta["roof"], "gsd": gsd, "tilt": meta["off_nadir_deg"],
                     "eave": meta["levels"]["eave_m"], "top": meta["levels"]["top_m"],
                     "default": (default.eave, default.ridge),
                     "shadow": (shadow.eave, shadow.top) if shadow.reason is None else None,
                     "shadow_leaning": (leaning.eave, leaning.top) if leaning.reason is None else None,
                     "lean": (lean_only.eave, lean_only.top) if lean_only.reason is None else None,
                     "both": (both.eave, both.top) if both.reason is None else None,
                     "rule": (both.eave, both.top) if both.reason is None else (default.eave, default.ridge),
                     "learned": (learned.eave, learned.top) if learned.reason is None else (default.eave, default.ridge),
                     "shadow_rule": (shadow.eave, shadow.top) if shadow.reason is None else (default.eave, default.ridge),
                     "lean_reason": lean[2], "shadow_reason": leaning.reason})
    print(f"{len(rows)} buildings read in {time.monotonic() - started:.1f} s")
    return rows


def summary(rows, key) -> str:
    pairs = [(row[key], row) for row in rows if row[key] is not None]
    if not pairs:
        return "   0"
    eave = np.array([value[0] - row["eave"] for value, row in pairs])
    top = np.array([value[1] - row["top"] for value, row in pairs])
    return (f"{len(pairs):4d}  eave {math.sqrt((eave ** 2).mean()):5.2f} {eave.mean():+5.2f} "
            f"(med |e| {np.median(np.abs(eave)):4.2f})  top {math.sqrt((top ** 2).mean()):5.2f} {top.mean():+5.2f} "
            f"(med |e| {np.median(np.abs(top)):4.2f})")


def in_band(value, low, high, bands) -> bool:
    return low <= value < high or (high == bands[-1][1] and value == high)


def report(rows) -> dict:
    groups = {"all": rows}
    for roof in sorted({row["roof"] for row in rows}):
        groups[roof] = [row for row in rows if row["roof"] == roof]
    for low, high in GSD_BANDS:
        groups[f"GSD {low:g}-{high:g}"] = [row for row in rows if in_band(row["gsd"], low, high, GSD_BANDS)]
    for low, high in TILT_BANDS:
        groups[f"tilt {low:g}-{high:g}"] = [row for row in rows if in_band(row["tilt"], low, high, TILT_BANDS)]
    print("group          cue                    n     eave RMSE bias (m)             top RMSE bias (m)")
    out = {}
    for group, members in groups.items():
        for label, key in (("default", "default"), ("shadow alone", "shadow"),
                           ("shadow, lean known", "shadow_leaning"), ("lean alone", "lean"),
                           ("shadow + lean", "both"), ("shadow rule", "shadow_rule"), ("image rule", "rule"),
                           ("rule, corrected", "learned")):
            line = summary(members, key)
            print(f"{group:14s} {label:18s} {line}")
            out.setdefault(group, {})[label] = line.strip()
    for cue in ("lean_reason", "shadow_reason"):
        reasons = {}
        for row in rows:
            if row[cue]:
                why = row[cue].split(" (")[0].split(":")[0]
                reasons[why] = reasons.get(why, 0) + 1
        print(f"not read ({cue.split('_')[0]}):", reasons)
        out[f"not read ({cue.split('_')[0]})"] = reasons
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.results.lean", description=__doc__.split("\n\n")[0])
    parser.add_argument("--generated", type=Path, required=True, help="an orthorectified generator folder")
    parser.add_argument("--limit", type=int, help="the first N buildings only")
    parser.add_argument("--json", type=Path, help="write the figures here too")
    args = parser.parse_args(argv)
    out = report(rows_of(args.generated, args.limit))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
