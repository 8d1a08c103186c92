"""Roof networks compared per roof type on a held-out generated set (docs/experiments/generated-data-study.md).

    python -m bench.results.synthetic_roofs --data data/synthetic_test_prepared --source data/synthetic_test \
        --roofnet runs/roofnet_ft_roofgraph/roofnet.pt --roofnet runs/roofnet_ft_synthetic/roofnet.pt \
        --out runs/synthetic_roofs.json

Per building and roof network: the automatic mask's IoU against the rendered
mask; with the rendered mask given, the roof height error in metres (the
relative field scaled by the building's own rise, on the roof's pixels); and
the extrusion of the read field with the building's own eave and top (from
meta/NAME.json, as a user gives them) scored against the Blender-sampled
points (F@0.001, CD, F@0.02, normalised frame of CONVENTIONS.md). The hip
prior and the oracle field, with the same levels, bound the figures. The
last two networks are then compared building by building (the second minus
the first, with a 95 % bootstrap interval; engine.training.statistics). Every
random draw is seeded, so two runs print the same tables.
"""
from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np

from engine.core.camera import Letterbox
from engine.data.dataset import PreparedDataset
from engine.training.metrics import cloud_metrics, mean_metrics
from engine.roof.prior import PRIOR_SEED, extrusion_in_source
from engine.roof.reading import read_roofs
from engine.roof.truth import building_levels, relative_roof
from engine.nets.checkpoints import load_roofnet
from engine.training.statistics import difference_table, differences


def building_rows(roofnets: dict, item: dict, meta: dict, points: int) -> dict:
    box = Letterbox(width=int(item["letterbox"][0]), height=int(item["letterbox"][1]))
    label = item["mask"].astype(bool)
    eave, top = building_levels(item)
    roof_pixels = label & (item["roof_height"] > 0)
    relative_truth = relative_roof(item)
    truth = item["points"].astype(np.float64)

    def scored(cloud):
        return cloud_metrics((cloud - item["centroid"]) / float(item["radius"]), truth)

    row = {"name": str(item["name"]), "roof": meta["roof"],
           "hip": scored(extrusion_in_source(label, box, points, "hip", PRIOR_SEED, eave=eave, ridge=top)),
           "oracle_field": scored(extrusion_in_source(label, box, points, "field", PRIOR_SEED, relative_truth,
                                                      eave=eave, ridge=top))}
    for name, roofnet in roofnets.items():
        found = read_roofs(roofnet, [item["image"]], None, strict=False)[0].square_mask
        given = read_roofs(roofnet, [item["image"]], [label], strict=False)[0].relative
        row[name] = {
            "mask_iou": float((found & label).sum() / max(1, (found | label).sum())),
            "height_mae_m": float(np.abs(given - relative_truth)[roof_pixels].mean() * (top - eave) * meta["gsd_m"]),
            **scored(extrusion_in_source(label, box, points, "field", PRIOR_SEED, given, eave=eave, ridge=top))}
    return row


def summary(rows: list[dict], names: list[str]) -> dict:
    groups = collections.defaultdict(list)
    for row in rows:
        groups[row["roof"]].append(row)
        groups["all"].append(row)
    out = {}
    for roof, members in sorted(groups.items()):
        out[roof] = {"buildings": len(members), "hip": mean_metrics([m["hip"] for m in members]),
                     "oracle_field": mean_metrics([m["oracle_field"] for m in members])}
        for name in names:
            values = [m[name] for m in members]
            out[roof][name] = {**mean_metrics(values),
                               "mask_iou": float(np.mean([v["mask_iou"] for v in values])),
                               "height_mae_m": float(np.mean([v["height_mae_m"] for v in values]))}
    return out


def tables(result: dict, names: list[str]) -> str:
    lines = ["| roof (buildings) | row | mask IoU (automatic) | height error m | F@0.001 | CD x 10^-3 | F@0.02 |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for roof, group in result.items():
        for name in ["hip", *names, "oracle_field"]:
            m = group[name]
            iou = f"{m['mask_iou']:.3f}" if "mask_iou" in m else ""
            err = f"{m['height_mae_m']:.2f}" if "height_mae_m" in m else ""
            lines.append(f"| {roof} ({group['buildings']}) | {name} | {iou} | {err} | {m['f_0.001']:.3f} | "
                         f"{m['cd'] * 1e3:.3f} | {m['f_0.02']:.3f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="the prepared generated test set")
    parser.add_argument("--source", required=True, help="the generated folder it was prepared from (meta/)")
    parser.add_argument("--roofnet", action="append", required=True, help="a roof-network checkpoint (repeatable)")
    parser.add_argument("--label", action="append", help="a name per --roofnet (default: its run folder's name)")
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--limit", type=int)
    parser.add_argument("--out", required=True, help="the JSON report (per building and per roof type)")
    args = parser.parse_args(argv)
    labels = args.label or [Path(path).parent.name for path in args.roofnet]
    roofnets = {label: load_roofnet(path) for label, path in zip(labels, args.roofnet)}
    dataset = PreparedDataset(args.data, split=None, limit=args.limit)
    rows = []
    for i in range(len(dataset)):
        item = dataset[i]
        meta = json.loads((Path(args.source) / "meta" / f"{item['name']}.json").read_text())
        rows.append(building_rows(roofnets, item, meta, args.points))
    result = summary(rows, labels)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    report = {"by_roof": result, "per_building": rows,
              "roofnets": {label: str(Path(path).resolve()) for label, path in zip(labels, args.roofnet)}}
    if len(labels) >= 2:  # the last two networks, paired: what the second adds over the first
        report["differences"] = differences(rows, labels[-2], labels[-1])
    Path(args.out).write_text(json.dumps(report, indent=1))
    print(tables(result, labels))
    if "differences" in report:
        print()
        print(difference_table(report["differences"], labels[-2], labels[-1]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
