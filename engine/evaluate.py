"""Evaluation on a prepared dataset: the model, the start it refines, and the baselines.

Rows: ``model`` (the reverse process from the start), ``start`` (the
extrusion it starts from: the roof network's height field, or the hip rule
with ``roof="hip"``), ``hip`` (the hip rule of the same mask), ``flat_roof``
(the flat extrusion of the mask), and with the label masks ``oracle_field``
(the true roof height field extruded the same way: an upper bound of the
start). ``masks="network"`` takes the roof network's automatic masks instead
of the labels and reports their IoU against the labels (letterboxed pixels).

Each reconstruction uses only what inference has (image, mask, crop size):
it is mapped into the building frame through its start's frame, then into
the ground truth's normalised frame, and scored there (CONVENTIONS.md).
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
from .prior import PRIOR_SEED, extrusion_in_source
from .roof.truth import relative_roof

ROWS = ("model", "start", "hip", "flat_roof", "oracle_field")
MASK_SOURCES = ("label", "network")


def evaluate(data, checkpoint=None, split: str = "val", limit: int | None = None, points: int = 10000,
             sampler: str | None = None, steps: int | None = None, seed: int = 0, device: str = "cpu",
             batch: int = 4, progress: bool = True, start_t: int | None = None,
             start_noise: float | None = None, roof: str = "network", masks: str = "label",
             roof_checkpoint=None) -> dict:
    """Score a checkpoint (default: the bundled model) on a split of a prepared dataset."""
    from .roof.weights import load_roofnet

    model, payload = load_model(checkpoint, device)
    roofnet = load_roofnet(roof_checkpoint, device) if roof == "network" or masks == "network" else None
    report = evaluate_model(model, PreparedDataset(data, split=split, limit=limit), points, sampler, steps, seed,
                            device, batch, progress, start_t, start_noise, roofnet, roof, masks)
    report["settings"].update(checkpoint=str(checkpoint or "bundled default"), split=split,
                              roof_checkpoint=str(roof_checkpoint or "bundled default") if roofnet else None,
                              training_step=payload.get("extra", {}).get("step"))
    return report


def evaluate_model(model, dataset: PreparedDataset, points: int = 10000, sampler: str | None = None,
                   steps: int | None = None, seed: int = 0, device: str = "cpu", batch: int = 4,
                   progress: bool = True, start_t: int | None = None, start_noise: float | None = None,
                   roofnet=None, roof: str = "network", masks: str = "label") -> dict:
    from .roof.segment import read_roofs

    if masks not in MASK_SOURCES:
        raise ValueError(f"unknown mask source {masks!r}; use one of {MASK_SOURCES}")
    if roofnet is None and (roof == "network" or masks == "network"):
        raise ValueError("the roof network's roof or masks need roofnet")
    started = time.monotonic()
    per_building = []
    bar = tqdm(total=len(dataset), desc="evaluate", unit="building", disable=not progress)
    used_steps = None
    for first in range(0, len(dataset), batch):
        items = [dataset[i] for i in range(first, min(first + batch, len(dataset)))]
        boxes = [Letterbox(width=int(item["letterbox"][0]), height=int(item["letterbox"][1])) for item in items]
        labels = [item["mask"].astype(bool) for item in items]
        squares = [item["image"] for item in items]
        readings = None
        if roofnet is not None:
            readings = read_roofs(roofnet, squares, labels if masks == "label" else None, device=device, strict=False)
        building_masks = labels if masks == "label" else [reading.square_mask for reading in readings]
        roofs = [reading.relative for reading in readings] if roof == "network" else None
        starts, _, clouds, scheduler = reconstruct_squares(model, squares, building_masks, boxes, points, sampler,
                                                           steps, seed, device, start_t=start_t,
                                                           start_noise=start_noise, roofs=roofs)
        used_steps = len(scheduler.timesteps) if scheduler else 0
        for item, start, cloud, mask, label, box in zip(items, starts, clouds, building_masks, labels, boxes):
            truth = item["points"].astype(np.float64)

            def scored(building_points):
                return cloud_metrics((building_points - item["centroid"]) / float(item["radius"]), truth)

            row = {"name": str(item["name"]),
                   "model": scored(start.to_building(cloud)),
                   "start": scored(start.points),
                   "hip": scored(extrusion_in_source(mask, box, points, "hip", PRIOR_SEED)),
                   "flat_roof": scored(extrusion_in_source(mask, box, points, "flat"))}
            if masks == "label" and "roof_height" in item:
                row["oracle_field"] = scored(extrusion_in_source(label, box, points, "field", PRIOR_SEED,
                                                                 relative_roof(item)))
            if masks == "network":
                row["mask_iou"] = float((mask & label).sum() / max(1, (mask | label).sum()))
            per_building.append(row)
            bar.update(1)
    bar.close()
    config = model.config
    rows = [name for name in ROWS if name in per_building[0]] if per_building else []
    mask_iou = np.array([row["mask_iou"] for row in per_building if "mask_iou" in row])
    return {
        "buildings": len(per_building),
        "masks": masks,
        "roof": roof,
        "rows": rows,
        **({"mask_iou": {"mean": float(mask_iou.mean()), "p10": float(np.percentile(mask_iou, 10))}}
           if len(mask_iou) else {}),
        "settings": {"config": config.name, "points": points, "sampler": sampler or config.sampler,
                     "steps": used_steps, "seed": seed, "device": str(device),
                     "start_t": (start_t or config.start_t) if config.start == "prior" else None,
                     "start_noise": config.start_noise if start_noise is None else start_noise,
                     "seconds": round(time.monotonic() - started, 1)},
        **{name: mean_metrics([row[name] for row in per_building]) for name in rows},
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
    parser.add_argument("--roof", choices=["network", "hip"], default="network",
                        help="the start's roof: read by the roof network (default) or the hip rule of the mask")
    parser.add_argument("--masks", choices=MASK_SOURCES, default="label",
                        help="the label masks (default) or the roof network's automatic masks")
    parser.add_argument("--roof-checkpoint", help="a roof-network checkpoint (default: the bundled one)")
    parser.add_argument("--out", required=True, help="metrics.json to write")


def run(args) -> int:
    report = evaluate(args.data, args.checkpoint, args.split, args.limit, args.points, args.sampler, args.steps,
                      args.seed, args.device, args.batch, start_t=args.start_t, start_noise=args.start_noise,
                      roof=args.roof, masks=args.masks, roof_checkpoint=args.roof_checkpoint)
    with atomic_path(args.out) as temporary:
        temporary.write_text(json.dumps(report, indent=1))
    summary = "  ".join(f"{name}: F@0.001 {report[name]['f_0.001']:.3f} CD {report[name]['cd'] * 1e3:.3f}e-3 "
                        f"F@0.02 {report[name]['f_0.02']:.3f}" for name in report["rows"])
    if "mask_iou" in report:
        summary += f"  mask IoU: mean {report['mask_iou']['mean']:.3f}, p10 {report['mask_iou']['p10']:.3f}"
    print(f"{report['buildings']} buildings, {args.points} points, {report['settings']['sampler']} "
          f"{report['settings']['steps']} steps, seed {args.seed}: {summary}")
    return 0
