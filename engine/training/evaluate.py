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

import time

import numpy as np

from ..core.camera import Letterbox
from ..data.dataset import PreparedDataset
from ..diffusion.samplers import make_scheduler
from ..pipeline import ReconstructionPipeline
from ..roof.prior import PRIOR_SEED, extrusion_in_source
from ..roof.truth import relative_roof
from ..settings import EvaluateSettings
from .metrics import cloud_metrics, mean_metrics

ROWS = ("model", "start", "hip", "flat_roof", "oracle_field")


def evaluate(data, checkpoint=None, split: str = "val", limit: int | None = None, points: int = 10000,
             sampler: str | None = None, steps: int | None = None, seed: int = 0, device: str = "cpu",
             batch: int = 4, progress=None, start_t: int | None = None,
             start_noise: float | None = None, roof: str = "network", masks: str = "label",
             roof_checkpoint=None) -> dict:
    """Score a checkpoint (default: the bundled model) on a split of a prepared dataset.

    ``start_t`` and ``start_noise`` (a sweep of the start) replace the checkpoint's with a scheduler of their own.
    ``progress(done, total)``, if given, hears of every building scored.
    """
    EvaluateSettings(split=split, limit=limit, points=points, sampler=sampler, steps=steps, seed=seed, device=device,
                     batch=batch, start_t=start_t, start_noise=start_noise, roof=roof, masks=masks)  # checks them
    pipeline = ReconstructionPipeline.from_checkpoints(checkpoint, roof_checkpoint, device,
                                                       roof_network=roof == "network" or masks == "network")
    if start_t is not None or start_noise is not None:
        config = pipeline.config
        pipeline.scheduler = make_scheduler(config, sampler or config.sampler, steps, start_t=start_t,
                                            start_noise=start_noise)
    report = evaluate_pipeline(pipeline, PreparedDataset(data, split=split, limit=limit), points=points,
                               sampler=sampler, steps=steps, seed=seed, batch=batch, progress=progress, roof=roof,
                               masks=masks)
    report["settings"].update(checkpoint=str(checkpoint or "bundled default"), split=split,
                              roof_checkpoint=str(roof_checkpoint or "bundled default") if pipeline.roofnet else None,
                              training_step=pipeline.checkpoint_extra.get("step"))
    return report


def evaluate_pipeline(pipeline: ReconstructionPipeline, dataset: PreparedDataset, *, points: int = 10000,
                      sampler: str | None = None, steps: int | None = None, seed: int = 0, batch: int = 4,
                      progress=None, roof: str = "network", masks: str = "label") -> dict:
    """Score a pipeline on a prepared dataset (module docstring); the report's rows, per building and mean.
    ``progress(done, total)``, if given, hears of every building scored."""
    EvaluateSettings(points=points, sampler=sampler, steps=steps, seed=seed, batch=batch, roof=roof,
                     masks=masks)  # checks them
    started = time.monotonic()
    per_building = []
    if progress:
        progress(0, len(dataset))
    used_steps = None
    for first in range(0, len(dataset), batch):
        items = [dataset[i] for i in range(first, min(first + batch, len(dataset)))]
        boxes = [Letterbox(width=int(item["letterbox"][0]), height=int(item["letterbox"][1])) for item in items]
        labels = [item["mask"].astype(bool) for item in items]
        output = pipeline([item["image"] for item in items], labels if masks == "label" else None,
                          letterboxes=boxes, points=points, roof=roof, sampler=sampler, steps=steps, seed=seed,
                          strict=False)
        used_steps = output.steps
        for item, start, cloud, mask, label, box in zip(items, output.starts, output.clouds, output.masks, labels,
                                                        boxes):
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
            if progress:
                progress(len(per_building), len(dataset))
    config = pipeline.config
    scheduler = pipeline.scheduler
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
                     "steps": used_steps, "seed": seed, "device": str(pipeline.device),
                     "start_t": ((scheduler.timesteps[0] + 1) if scheduler else config.start_t)
                     if config.start == "prior" else None,
                     "start_noise": scheduler.start_noise if scheduler else config.start_noise,
                     "seconds": round(time.monotonic() - started, 1)},
        **{name: mean_metrics([row[name] for row in per_building]) for name in rows},
        "per_building": per_building,
    }
