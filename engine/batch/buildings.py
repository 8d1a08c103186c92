"""One batch of buildings, in a worker process or inline: each cut once, reconstructed together (a batch's
noise is drawn together), its heights read with the roof network's reading of that one call, its solid built,
its files and record written into the staging folder. Whatever fails for one building (its heights, its mesh,
its reconstruction) fails that building alone, recorded with the reason."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .cues import BlockCues, building_heights_read
from .plan import BuildingPlan, cut
from .store import record, write_record
from .writers import block_solid, heights_of_solid, to_block_frame, write_building


@dataclass(frozen=True)
class BlockContext:
    """What every job of a run shares (sent with each, small): the settings, the block's cues, where to write
    and the block frame."""

    settings: object  # engine.settings.BatchSettings
    cues: BlockCues
    stage: str
    transform: tuple
    crs: str | None
    origin: tuple


@dataclass
class Job:
    """One batch: its plans in order, the ids to do (the others were resumed) and its record's ``batch``."""

    plans: list[BuildingPlan]
    todo: list[str]
    batch: dict  # {"seed": ..., "ids": [...]}
    context: BlockContext


@dataclass
class Building:
    """A building as its files are written from it: id, where its crop sits in the orthophoto, its crop's mask,
    its heights and what to record."""

    id: str
    origin: tuple  # (col, row) of the crop's top-left pixel in the orthophoto
    mask: np.ndarray
    heights: object  # engine.heights.rule.Heights
    centroid: tuple
    reason: str | None
    warnings: list = field(default_factory=list)
    roof_source: str = "image"  # what shaped its roof: "surface" (the surface model's roof) or "image" (the network's)


def reconstruct(pipeline, pixels: list, points: int, seed: int) -> list:
    """(cloud in the crop's pixel frame, roof heights per crop pixel, roof network reading, letterbox) of each
    crop, all through the networks at once."""
    output = pipeline([item.crop for item in pixels], [item.mask for item in pixels], points=points, seed=seed)
    return [(output.building_points(i), output.roof_heights(i, item.mask), output.readings[i], output.letterboxes[i])
            for i, item in enumerate(pixels)]


def run_job(worker, job: Job) -> list[dict]:
    """One batch with a worker's ``pipeline``, ``correction`` and ``photo`` (``engine.batch.runner.Worker``):
    reconstruct it whole, then each building of ``todo``: heights, solid, files, record. Returns their
    records."""
    settings = job.context.settings
    results, pixels = {}, {}
    for plan in job.plans:
        try:
            pixels[plan.id] = cut(plan, worker.photo)
        except Exception as error:  # noqa: BLE001 - a building that cannot be cut fails alone
            results[plan.id] = f"its pixels could not be cut: {error}"
    cut_out = [plan for plan in job.plans if plan.id in pixels]
    try:
        results.update(zip((plan.id for plan in cut_out),
                           reconstruct(worker.pipeline, [pixels[plan.id] for plan in cut_out], settings.points,
                                       job.batch["seed"])))
    except Exception:  # noqa: BLE001 - retry one at a time, so one bad building fails alone
        for plan in cut_out:
            try:
                results[plan.id] = reconstruct(worker.pipeline, [pixels[plan.id]], settings.points,
                                               job.batch["seed"])[0]
            except Exception as error:  # noqa: BLE001
                results[plan.id] = f"reconstruction failed: {error}"
    return [finish(worker, plan, pixels.get(plan.id), results[plan.id], job)
            for plan in job.plans if plan.id in job.todo]


def finish(worker, plan: BuildingPlan, pixels, result, job: Job) -> dict:
    """One reconstructed building's heights, solid and files (``result``: what :func:`reconstruct` gave, or why
    it failed), or its failure record."""
    context = job.context
    settings, stage = context.settings, Path(context.stage)

    def failed(why: str, heights=None) -> dict:
        entry = record(plan.id, "failed", why, None, plan.centroid, heights, plan.warnings)
        return write_record(stage, entry, settings, job.batch)

    if isinstance(result, str):
        return failed(result)
    cloud, roof, reading, letterbox = result
    try:
        roof_fields = None
        if context.cues.sun is not None and settings.height_correction == "learned":
            from ..heights.rise import fields_from_reading

            roof_fields = fields_from_reading(pixels.crop, reading, letterbox, worker.photo.gsd)
        heights = building_heights_read(plan, pixels, worker.photo.gsd, settings, context.cues, worker.correction,
                                        worker.pipeline.roofnet, roof_fields)
    except Exception as error:  # noqa: BLE001 - one building's heights fail that building alone
        return failed(f"height reading failed: {error}")
    # The surface model's roof shapes the cloud and the solid where it decided the heights and holds the roof.
    measured = plan.surface_roof if heights.source == "surface" else None
    building = Building(plan.id, plan.crop[:2], pixels.mask, heights, plan.centroid, plan.reason,
                        plan.warnings + list(heights.notes), "surface" if measured is not None else "image")
    solid = None
    if settings.mesh or settings.cityjson:
        try:
            solid = block_solid(building, cloud, roof, context.transform, context.origin, measured)
            building.heights = heights_of_solid(heights, solid)  # the record says what the solid is
        except Exception as error:  # noqa: BLE001 - one building's mesh fails that building alone
            return failed(f"mesh failed: {error}", heights)
    points = to_block_frame(building, cloud, context.transform, context.origin)
    if measured is not None:
        from ..heights.surface import roof_shaped_heights

        points[:, 2] = roof_shaped_heights(cloud, measured, heights.base)
    return write_building(stage, building, points, context.crs, context.origin, settings, job.batch, solid)
