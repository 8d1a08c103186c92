"""Ways to apply the refinement's one reverse step, scored against its start on training buildings.

    python -m bench.experiments.refinement_probe [--split train] [--buildings 16] [--roofnet CKPT]

Per building (label mask, the roof network's field, 10,000 points, seed 0):
the start alone, the refined cloud, the start with only the refined heights
(x, y kept), and the start moved by the refinement's displacements averaged
over each point's k nearest start points (k = 8, 32, 128), which keeps the
step's systematic part and drops its per-point scatter. Mean F@0.001, CD and
F@0.02 in the ground truth's normalised frame.
"""
from __future__ import annotations

import argparse
import sys

import numpy as np
from scipy.spatial import cKDTree

from engine.core.camera import Letterbox
from engine.data.dataset import PreparedDataset
from engine.pipeline import ReconstructionPipeline
from engine.training.metrics import cloud_metrics, mean_metrics

NEIGHBOURS = (8, 32, 128)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/roofgraph")
    parser.add_argument("--split", default="train")
    parser.add_argument("--buildings", type=int, default=16)
    parser.add_argument("--roofnet", help="default: the bundled one")
    args = parser.parse_args(argv)
    pipeline = ReconstructionPipeline.from_checkpoints(None, args.roofnet)
    dataset = PreparedDataset(args.data, split=args.split, limit=args.buildings)
    rows: dict = {}
    for i in range(len(dataset)):
        item = dataset[i]
        box = Letterbox(width=int(item["letterbox"][0]), height=int(item["letterbox"][1]))
        label = item["mask"].astype(bool)
        output = pipeline([item["image"]], [label], letterboxes=[box], points=10000, steps=1, strict=False)
        prior, cloud = output.starts[0], output.clouds[0]
        start, truth = prior.normalised, item["points"].astype(np.float64)
        heights_only = start.copy()
        heights_only[:, 2] = cloud[:, 2]
        candidates = {"start": start, "refined": cloud, "refined heights only": heights_only}
        _, nearest = cKDTree(start).query(start, k=max(NEIGHBOURS))
        for k in NEIGHBOURS:
            candidates[f"displacement averaged over {k}"] = start + (cloud - start)[nearest[:, :k]].mean(axis=1)
        for name, points in candidates.items():
            building = prior.to_building(points)
            rows.setdefault(name, []).append(cloud_metrics((building - item["centroid"]) / float(item["radius"]), truth))
    print(f"{len(dataset)} {args.split} buildings | F@0.001 | CD x 10^-3 | F@0.02")
    for name, scores in rows.items():
        m = mean_metrics(scores)
        print(f"{name} | {m['f_0.001']:.3f} | {m['cd'] * 1e3:.3f} | {m['f_0.02']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
