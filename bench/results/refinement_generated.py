"""Does the refinement's step help on buildings unlike the RoofGraphDataset's? Scored on a generated test set.

    python -m bench.results.refinement_generated --data data/synthetic_test_prepared --source data/synthetic_test \
        [--checkpoint CKPT] [--roofnet CKPT] [--limit N]

Per building (the rendered mask given, the roof network's field, 10,000 points,
seed 0), as a user with true heights gets it: ``reconstruct`` in source pixels
on the training data's levels (the start alone, ``--steps 0``, and with the
refinement's step, ``--steps 1``), then its heights put on the building's own
eave and top (from meta/NAME.json) by the mapping that ``--gsd`` with
``--eave-height``/``--ridge-height`` applies (``engine.heights.rule.metric_z``).
Prints F@0.001, CD and F@0.02 per roof type for both, and the step minus the
start paired over the buildings, with a 95 % bootstrap interval.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from engine.core.camera import Letterbox
from engine.data.dataset import PreparedDataset
from engine.heights.rule import Heights, metric_z
from engine.pipeline import ReconstructionPipeline
from engine.roof.truth import building_levels
from engine.training.metrics import cloud_metrics, mean_metrics
from engine.training.statistics import METRICS, paired


def scores(pipeline: ReconstructionPipeline, item: dict, points: int) -> dict:
    box = Letterbox(width=int(item["letterbox"][0]), height=int(item["letterbox"][1]))
    eave, top = building_levels(item)
    # One reconstruction gives both: its start's cloud is what --steps 0 returns, its cloud the step.
    output = pipeline([item["image"]], [item["mask"].astype(bool)], letterboxes=[box], points=points, steps=1,
                      strict=False)
    prior, cloud = output.starts[0], output.clouds[0]
    out = {}
    for name, points_normalised in (("start", prior.normalised), ("refined", cloud)):
        building = prior.to_building(points_normalised)
        building[:, 2] = metric_z(building[:, 2], Heights(eave=eave, ridge=top), float(building[:, 2].max()))
        out[name] = cloud_metrics((building - item["centroid"]) / float(item["radius"]),
                                  item["points"].astype(np.float64))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/synthetic_test_prepared")
    parser.add_argument("--source", default="data/synthetic_test", help="the generated folder (meta/)")
    parser.add_argument("--checkpoint", help="the refinement (default: the bundled one)")
    parser.add_argument("--roofnet", help="default: the bundled one")
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--limit", type=int)
    parser.add_argument("--out", help="a JSON file for the per-building scores")
    args = parser.parse_args(argv)
    pipeline = ReconstructionPipeline.from_checkpoints(args.checkpoint, args.roofnet)
    dataset = PreparedDataset(args.data, split=None, limit=args.limit)
    rows = []
    for i in range(len(dataset)):
        item = dataset[i]
        meta = json.loads((Path(args.source) / "meta" / f"{item['name']}.json").read_text())
        rows.append({"name": str(item["name"]), "roof": meta["roof"], **scores(pipeline, item, args.points)})
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(rows, indent=1))
    print(f"{len(rows)} generated buildings, {args.points} points, seed 0, rendered masks")
    print("| roof (buildings) | start F@0.001 / CD x 10^-3 / F@0.02 | refined | refined - start (95 % interval) |")
    print("| --- | --- | --- | --- |")
    for roof in sorted({row["roof"] for row in rows}) + ["all"]:
        chosen = [row for row in rows if roof in ("all", row["roof"])]
        means = {name: mean_metrics([row[name] for row in chosen]) for name in ("start", "refined")}
        cells = [" / ".join(f"{means[name][m] * (1e3 if m == 'cd' else 1):.3f}" for m in METRICS)
                 for name in ("start", "refined")]
        change = []
        for m in METRICS:
            d = paired(np.array([row["start"][m] for row in chosen]), np.array([row["refined"][m] for row in chosen]))
            scale = 1e3 if m == "cd" else 1.0
            low, high = (v * scale for v in d["interval_95"])
            change.append(f"{d['b_minus_a'] * scale:+.3f} [{low:+.3f}, {high:+.3f}]")
        print(f"| {roof} ({len(chosen)}) | {cells[0]} | {cells[1]} | {' / '.join(change)} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
