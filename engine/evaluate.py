"""Evaluation on a prepared dataset: the model, its hip-roof prior and the flat-roof baseline.

Each reconstruction uses only what inference has (image, mask, crop size):
it is mapped into the building frame through its mask's prior frame, then
into the ground truth's normalised frame, and scored there (CONVENTIONS.md).
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np
from tqdm import tqdm

from .camera import Letterbox
from .dataset import PreparedDataset
from .io import atomic_path, load_model
from .metrics import cloud_metrics, mean_metrics
from .pipeline import reconstruct_squares
from .prior import extrusion_in_source

ROWS = ("model", "prior", "flat_roof")


def evaluate(data, checkpoint=None, split: str = "val", limit: int | None = None, points: int = 10000,
             sampler: str | None = None, steps: int | None = None, seed: int = 0, device: str = "cpu",
             batch: int = 4, progress: bool = True, start_t: int | None = None,
             start_noise: float | None = None) -> dict:
    """Score a checkpoint (default: the bundled model) on a split of a prepared dataset."""
    model, payload = load_model(checkpoint, device)
    report = evaluate_model(model, PreparedDataset(data, split=split, limit=limit), points, sampler, steps, seed,
                            device, batch, progress, start_t, start_noise)
    report["settings"].update(checkpoint=str(checkpoint or "bundled default"), split=split,
                              training_step=payload.get("extra", {}).get("step"))
    return report


def evaluate_model(model, dataset: PreparedDataset, points: int = 10000, sampler: str | None = None,
                   steps: int | None = None, seed: int = 0, device: str = "cpu", batch: int = 4,
                   progress: bool = True, start_t: int | None = None, start_noise: float | None = None) -> dict:
    started = time.monotonic()
    per_building = []
    bar = tqdm(total=len(dataset), desc="evaluate", unit="building", disable=not progress)
    used_steps = None
    for first in range(0, len(dataset), batch):
        items = [dataset[i] for i in range(first, min(first + batch, len(dataset)))]
        boxes = [Letterbox(width=int(item["letterbox"][0]), height=int(item["letterbox"][1])) for item in items]
        masks = [item["mask"].astype(bool) for item in items]
        priors, _, clouds, scheduler = reconstruct_squares(model, [item["image"] for item in items], masks, boxes,
                                                        points, sampler, steps, seed, device,
                                                        start_t=start_t, start_noise=start_noise)
        used_steps = len(scheduler.timesteps)
        for item, prior, cloud, mask, box in zip(items, priors, clouds, masks, boxes):
            truth = item["points"].astype(np.float64)

            def scored(building_points):
                return cloud_metrics((building_points - item["centroid"]) / float(item["radius"]), truth)

            row = {"name": str(item["name"]),
                   "model": scored(prior.to_building(cloud)),
                   "prior": scored(prior.points),
                   "flat_roof": scored(extrusion_in_source(mask, box, points, "flat"))}
            per_building.append(row)
            bar.update(1)
    bar.close()
    config = model.config
    return {
        "buildings": len(per_building),
        "settings": {"config": config.name, "points": points, "sampler": sampler or config.sampler,
                     "steps": used_steps, "seed": seed, "device": str(device),
                     "start_t": (start_t or config.start_t) if config.start == "prior" else None,
                     "start_noise": config.start_noise if start_noise is None else start_noise,
                     "seconds": round(time.monotonic() - started, 1)},
        **{name: mean_metrics([row[name] for row in per_building]) for name in ROWS},
        "per_building": per_building,
    }


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="a prepared dataset (python -m engine prepare)")
    parser.add_argument("--checkpoint", help="default: the bundled model")
    parser.add_argument("--split", default="val", choices=["train", "val"])
    parser.add_argument("--limit", type=int)
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--sampler", choices=["ddpm", "ddim"])
    parser.add_argument("--steps", type=int)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--batch", type=int, default=4, help="buildings sampled together")
    parser.add_argument("--start-t", type=int, help="prior start: the first timestep (default: the checkpoint's)")
    parser.add_argument("--start-noise", type=float, help="prior start: share of the forward noise added (0..1)")
    parser.add_argument("--out", required=True, help="metrics.json to write")


def run(args) -> int:
    report = evaluate(args.data, args.checkpoint, args.split, args.limit, args.points, args.sampler, args.steps,
                      args.seed, args.device, args.batch, start_t=args.start_t, start_noise=args.start_noise)
    with atomic_path(args.out) as temporary:
        temporary.write_text(json.dumps(report, indent=1))
    summary = "  ".join(f"{name}: F@0.001 {report[name]['f_0.001']:.3f} CD {report[name]['cd'] * 1e3:.3f}e-3 "
                        f"F@0.02 {report[name]['f_0.02']:.3f}" for name in ROWS)
    print(f"{report['buildings']} buildings, {args.points} points, {report['settings']['sampler']} "
          f"{report['settings']['steps']} steps, seed {args.seed}: {summary}")
    return 0
