"""``run_batch``: the orchestration of a block (engine.batch's docstring says what it writes)."""
from __future__ import annotations

import math
import os
import time
from contextlib import nullcontext
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..core.files import STAGING_PREFIX, check_output_folder, refuse_inputs_as_output
from ..errors import Cancelled, EngineError
from ..geo.footprints import read_footprints
from ..geo.orthophoto import read_orthophoto, world_file
from ..heights.calibrate import read_known_heights
from ..heights.surface import file_identity, open_surface_model, surface_files
from ..settings import MAX_SEED, BatchRun, SettingError, check_gsd, implausible_gsd, most_workers
from ..settings import BatchSettings as Settings
from .buildings import BlockContext, Job
from .cues import block_cues, block_knowledge
from .plan import BuildingPlan, Footprints, crop_mask, plan_building
from .runner import Runner, distributed
from .store import (building_inputs, check_commit, check_folders, check_ours, commit, record, record_ids,
                    remove_leftovers, resumed_entry, run_lock, stored_entry)
from .writers import write_block


def run_batch(image, footprints, out, *, id_field: str | None = None, settings: Settings | None = None,
              workers: int | None = None, limit: int | None = None, device: str = "cpu", force_gsd: bool = False,
              prune: bool = False, progress=None, cancel=None, pipeline=None) -> dict:
    """Reconstruct every footprint (engine.batch's docstring); returns the manifest (written only by rank 0).

    ``pipeline``: the models for work in this process (one worker or torchrun; default: built from
    ``settings.checkpoint``); worker processes build their own. ``force_gsd`` takes an orthophoto whose pixel
    size is outside the plausible range (engine.settings.check_gsd). ``prune``: remove the records and files
    of OUT's buildings no longer in the footprints (the manifest's ``pruned`` counts them); without, a run over
    a subset (``limit``, a shorter file) leaves the others alone.
    """
    from ..nets.checkpoints import read_checkpoint, read_index

    settings = settings or Settings()
    started = time.monotonic()
    out = Path(out)
    # Everything that can stop the whole run is checked before any work or any file (the settings when made).
    BatchRun(limit=limit, workers=workers, device=device, force_gsd=force_gsd)
    if device != "cpu":  # whether torch sees the GPU; the CPU needs no torch in this process
        from ..nets.device import resolve_device

        resolve_device(device)
    read_index(settings.pipeline)
    photo = read_orthophoto(image)
    try:
        check_gsd(photo.gsd, force_gsd)
    except SettingError as error:
        raise EngineError(f"orthophoto {image}: its pixel size {error.problem}") from None
    if photo.valid is not None and not photo.valid.any():
        raise EngineError(f"orthophoto {image} holds no data: every pixel is nodata (its nodata value, NaN or "
                          f"transparent); give the image with its pixels")
    warnings = implausible_gsd(photo.gsd)  # the run's, in the manifest
    found = read_footprints(footprints, photo.crs, id_field)
    ids = found.ids  # where their ids came from, for the manifest
    if not found:
        raise EngineError(f"footprints {footprints} hold no features: give a GeoJSON FeatureCollection of building "
                          f"polygons")
    every_id = {footprint.id for footprint in found}  # before limit: prune takes what the file no longer names
    if limit is not None:
        found = found[:limit]
    last_seed = settings.seed + math.ceil(len(found) / settings.batch_size) - 1  # a batch's seed is seed + its number
    if last_seed > MAX_SEED:
        raise EngineError(f"--seed {settings.seed} is too large for {len(found)} footprints in batches of "
                          f"{settings.batch_size}: the last batch's seed would be {last_seed}, past {MAX_SEED}; give "
                          f"--seed {MAX_SEED - (last_seed - settings.seed)} or less")
    files = surface_files(settings.ndsm, settings.dsm, settings.dtm, settings.lidar)
    refuse_inputs_as_output(out, {"orthophoto": image, "orthophoto's world file": world_file(Path(image)),
                                  "footprints": footprints, **{f"--{role} file": path for role, path in files.items()},
                                  **({"--known-heights file": settings.known_heights} if settings.known_heights else {})},
                            "--out", folder=True)
    check_output_folder(out)
    check_folders(out, out / STAGING_PREFIX, [footprint.id for footprint in found])
    check_ours(out)
    settings = replace(settings, surface_identity={role: file_identity(path) for role, path in files.items()})
    known = {}
    if settings.known_heights is not None:
        known = read_known_heights(settings.known_heights)
        settings = replace(settings, known_heights_identity=file_identity(settings.known_heights))
        strangers = sorted(set(known) - every_id)
        if strangers:
            warnings = [*warnings, f"--known-heights names {len(strangers)} buildings not among the footprints "
                                   f"(the first: {', '.join(map(repr, strangers[:3]))}): their heights are not used"]
    origin = block_origin(found, photo, image, footprints)
    rank, world = distributed()
    # One run per folder (torchrun: rank 0 holds it for all); a killed run's lock is taken over, said in warnings.
    with run_lock(out) if rank == 0 else nullcontext() as taken_over:
        if taken_over is not None:
            warnings = [*warnings, taken_over]
        # torchrun runs a process per share already; by default a worker per core, as many as the memory holds
        requested = 1 if world > 1 else workers or min(os.cpu_count() or 1, most_workers() or os.cpu_count() or 1)
        pool_size = min(requested, math.ceil(len(found) / settings.batch_size))
        # The pool starts first: its workers load their models while this process plans the block.
        with Runner(photo, settings, device, pool_size, pipeline) as runner:
            if settings.checkpoint is not None:  # read while the workers start (torch.load)
                read_checkpoint(settings.checkpoint)
            footprints_around = Footprints(found) if settings.heights != "default" else None
            cues = block_cues(photo, found, settings, footprints_around)
            plans, entries, surface_facts = plan_block(found, photo, settings, cues, footprints_around, files)
            plans = on_data(plans, photo, entries)
            informed = block_knowledge(cues, plans, photo, found, settings, known, footprints_around)
            if informed.sun != cues.sun:  # the known buildings gave the sun: the shadows' windows follow it
                plans, entries, surface_facts = plan_block(found, photo, settings, informed, footprints_around, files)
                plans = on_data(plans, photo, entries)  # the new entries hold the nodata failures again
            cues = informed
            stage = out / STAGING_PREFIX
            if rank == 0:
                remove_leftovers(out, stage)
            if world > 1:
                import torch.distributed as dist

                dist.barrier()  # no rank writes before the leftovers are gone
            context = BlockContext(settings, cues, str(stage), photo.transform, photo.crs, origin)
            image_identity = file_identity(image)
            inputs = {item.id: building_inputs(found[item.index], item, photo, image_identity, origin, cues)
                      for item in plans}
            jobs, batches, roots, redone = batch_jobs(plans, inputs, context, out, entries, rank, world)
            resumed = len(roots)
            total, finished = len(plans), resumed
            if progress is not None:
                progress(finished, total)
            for batch_entries in runner.results(jobs):
                for entry in batch_entries:
                    entries[entry["id"]], roots[entry["id"]] = entry, stage
                finished += len(batch_entries)
                if progress is not None:
                    progress(finished, total)
                if cancel is not None and cancel.is_set():
                    raise Cancelled("batch cancelled; a re-run resumes from the buildings already written")
        if world > 1:
            import torch.distributed as dist

            dist.barrier()
            if rank != 0:
                return {}
            gather_ranks(plans, batches, stage, out, settings, entries, roots)
        buildings = [entries[f.id] for f in found if f.id in entries]
        check_commit(out, footprints, buildings)
        pruned = [building_id for building_id in record_ids(out / "buildings") if building_id not in every_id] \
            if prune and (out / "buildings").is_dir() else []
        manifest = write_block(stage, photo, footprints, buildings, roots, origin, settings, resumed,
                               time.monotonic() - started, warnings, cues.sun_facts, cues.view_facts, surface_facts,
                               ids.as_dict(), len(pruned), redone)
        commit(out, stage, buildings, roots, pruned)
        return manifest


def plan_block(found, photo, settings, cues, footprints_around, files) -> tuple:
    """(plans, records of the footprints that cannot be built by id, the surface model's facts or None): each
    footprint planned in order, its heights from the surface model ``files`` name where given."""
    plans, entries = [], {}
    surface_model = open_surface_model(files, photo.crs, photo.bounds)
    try:
        for index, footprint in enumerate(found):
            planned = plan_building(footprint, index, photo, settings, cues, footprints_around, surface_model)
            if isinstance(planned, BuildingPlan):
                plans.append(planned)
            else:
                entries[footprint.id] = planned
    finally:
        if surface_model is not None:
            surface_model.close()
    return plans, entries, surface_model.facts() if surface_model is not None else None


def on_data(plans, photo, entries: dict) -> list:
    """The plans whose footprint has pixels holding data in the orthophoto (``photo.valid``), one partly on
    nodata warned of; each other one fails into ``entries``, saying why (its crop holds nothing to read)."""
    if photo.valid is None:
        return plans
    kept = []
    for item in plans:
        col0, row0, col1, row1 = item.crop
        valid = photo.valid[row0:row1, col0:col1]
        if not valid.all():
            footprint = valid[crop_mask(item.polygon, photo, item.crop)]
            if not footprint.any():
                entries[item.id] = record(item.id, "failed", "its footprint's pixels in the orthophoto are all "
                                          "nodata (its nodata value, NaN or transparent): nothing to reconstruct it "
                                          "from", centroid=item.centroid, warnings=item.warnings)
                continue
            if not footprint.all():
                item.warnings.append(f"{footprint.size - int(footprint.sum())} of its footprint's {footprint.size} "
                                     f"pixels in the orthophoto are nodata")
        kept.append(item)
    return kept


def batch_jobs(plans, inputs: dict, context: BlockContext, out: Path, entries: dict, rank: int, world: int) -> tuple:
    """(this rank's jobs, each plan's batch by id, the root of each resumed building by id, why each building
    whose done record was not taken is redone, by id): the plans cut into batches, each batch's seed the run's
    plus its number, with its buildings' ``inputs`` (engine.batch.store.building_inputs, by id); a building whose
    record (staged or in OUT) is done with these settings in this batch from these inputs is resumed into
    ``entries``, the rest of its batch is to do."""
    settings, stage = context.settings, Path(context.stage)
    jobs, batches, roots, redone = [], {}, {}, {}
    for number, start in enumerate(range(0, len(plans), settings.batch_size)):
        batch = plans[start:start + settings.batch_size]
        plan = {"seed": settings.seed + number, "ids": [item.id for item in batch],
                "inputs": {item.id: inputs[item.id] for item in batch}}
        for item in batch:
            batches[item.id] = plan
            found_entry, why = resumed_entry((stage, out), item.id, settings, plan)
            if found_entry is not None:
                entries[item.id], roots[item.id] = found_entry
            elif why is not None:
                redone[item.id] = why
        todo = [item.id for item in batch if item.id not in roots]
        if number % world == rank and todo:
            jobs.append(Job(batch, todo, plan, context))
    return jobs, batches, roots, redone


def gather_ranks(plans, batches: dict, stage: Path, out: Path, settings, entries: dict, roots: dict) -> None:
    """Under torchrun, on rank 0: the other ranks' buildings into ``entries`` and ``roots``, from their records
    (a failed one's staged record)."""
    for item in plans:
        if item.id not in roots:
            found_entry, _ = resumed_entry((stage, out), item.id, settings, batches[item.id])
            if found_entry is None:  # failed on another rank
                found_entry = stored_entry(stage, item.id, settings, batches[item.id]), stage
            entries[item.id], roots[item.id] = found_entry


def block_origin(found, photo, image, footprints) -> tuple:
    """The block frame's origin: the centre of the footprints that touch the orthophoto, rounded to metres;
    none touching it is refused."""
    from shapely.geometry import box

    image_box = box(*photo.bounds)
    touching = [f for f in found if f.geometry is not None and not f.geometry.is_empty
                and f.geometry.intersects(image_box)]
    if not touching:
        raise EngineError(f"no footprint of {footprints} intersects the orthophoto {image} "
                          f"(bounds {tuple(round(v, 1) for v in photo.bounds)} in its CRS): check both cover the "
                          f"same place and the footprints' CRS")
    left, bottom, right, top = np.array([f.geometry.bounds for f in touching]).T
    return float(round((left.min() + right.max()) / 2.0)), float(round((bottom.min() + top.max()) / 2.0))
