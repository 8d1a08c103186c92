"""City blocks: every footprint over a georeferenced orthophoto reconstructed in metres, in one run.

``run_batch(image, footprints, out, ...)`` cuts each footprint's crop with a
margin (as the training crops have), rasterises the footprint as its mask,
reconstructs the crops several at a time (a ``ReconstructionPipeline`` call)
in worker processes, maps each cloud onto its metric heights
(``engine.geo.heights``) and writes, atomically:

- ``OUT/buildings/ID.ply``: x, y in the image's CRS minus the block's origin, z above the ground (metres);
- ``OUT/buildings/ID.json``: the building's record (what resume reads);
- ``OUT/block.ply`` (local coordinates, a ``building`` index per point) and ``OUT/block.las`` (CRS
  coordinates, the CRS in its header, a ``building`` extra dimension);
- with ``--mesh``: ``OUT/buildings/ID.glb`` and ``OUT/block.glb`` (the solids, block frame, +Y up as glTF is);
- with ``--cityjson``: ``OUT/buildings/ID.city.json`` and ``OUT/block.city.json`` (CityJSON 2.0 in the CRS);
- ``OUT/orthophoto.png``: the 8-bit RGB the network saw, for the Blender import;
- ``OUT/manifest.json``: the run (README, "True size and city blocks").

A re-run skips buildings whose record says done with the same settings, so an
interrupted run loses only the buildings in flight. Under ``torchrun`` each
rank takes every WORLD-th batch of the same deterministic list and rank 0
merges; batches, seeds and so results are those of a single process.
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .errors import EngineError
from .geo.footprints import clean_polygon, rasterise, read_footprints
from .geo.heights import Heights, building_heights, metric_points, roof_half_span
from .geo.orthophoto import read_orthophoto
from .core.files import atomic_path, read_ply, write_ply
from .settings import MARGIN_SHARE, BatchRun, SettingError, check_gsd, implausible_gsd
from .settings import BatchSettings as Settings  # what a building's result depends on

MIN_PIXELS = 64  # a footprint smaller than this many pixels is too small to reconstruct
PLAUSIBLE_AREA = (10.0, 10000.0)  # square metres: footprints outside are built but warned of
MANIFEST_VERSION = 1


@dataclass
class Task:
    """One footprint ready for the network: its crop, mask and heights."""

    id: str
    index: int
    crop: np.ndarray
    mask: np.ndarray
    origin: tuple  # (col, row) of the crop's top-left pixel in the orthophoto
    heights: Heights
    centroid: tuple
    reason: str | None
    warnings: list = field(default_factory=list)  # plausibility: the footprint's, its heights'


def record(building_id, status, reason=None, ply=None, centroid=None, heights: Heights | None = None,
           warnings=()) -> dict:
    return {"id": building_id, "status": status, "reason": reason, "ply": ply,
            "centroid": list(centroid) if centroid is not None else None,
            "eave_height": heights.eave if heights else None, "top_height": heights.ridge if heights else None,
            "height_source": heights.source if heights else None,
            "roof_shape": heights.roof_shape if heights else None, "warnings": list(warnings)}


def prepare(footprint, index: int, photo, settings: Settings):
    """A Task, or the record of a footprint that cannot be reconstructed (skipped or failed) and why."""
    from shapely.geometry import box

    polygon, notes = clean_polygon(footprint.geometry)
    if polygon is None:
        return record(footprint.id, "failed", footprint.problem or notes, warnings=footprint.warnings)
    warnings = list(footprint.warnings)
    low, high = PLAUSIBLE_AREA
    if not low <= polygon.area <= high:
        warnings.append(f"footprint of {polygon.area:.6g} m² is outside the plausible {low:g}..{high:g} m²")
    centroid = (float(polygon.centroid.x), float(polygon.centroid.y))
    image_box = box(*photo.bounds)
    inside = polygon.intersection(image_box).area / polygon.area if polygon.area > 0 else 0.0
    if inside <= 0:
        return record(footprint.id, "skipped", "outside the image", centroid=centroid, warnings=warnings)
    if inside < 0.999:
        return record(footprint.id, "skipped", f"partly outside the image ({inside:.0%} inside): its crop would cut "
                      f"the building", centroid=centroid, warnings=warnings)
    pixels = photo.to_pixels(np.asarray(polygon.exterior.coords)[:, :2])
    low, high = pixels.min(axis=0), pixels.max(axis=0)
    margin = settings.margin if settings.margin is not None else MARGIN_SHARE * float((high - low).max())
    height, width = photo.rgb.shape[:2]
    col0, row0 = (max(int(math.floor(v - margin)), 0) for v in low)
    col1, row1 = min(int(math.ceil(high[0] + margin)), width), min(int(math.ceil(high[1] + margin)), height)
    mask = rasterise(polygon, photo.to_pixels, (col0, row0), (row1 - row0, col1 - col0))
    if mask.sum() < MIN_PIXELS:
        return record(footprint.id, "skipped", f"too small to reconstruct ({int(mask.sum())} pixels, at least "
                      f"{MIN_PIXELS})", centroid=centroid, warnings=warnings)
    try:
        heights = building_heights(roof_half_span(mask, photo.gsd), settings.eave_height, settings.ridge_height,
                                   settings.storeys, footprint.attributes, settings.fields)
    except EngineError as error:
        return record(footprint.id, "failed", str(error), centroid=centroid, warnings=warnings)
    crop = photo.rgb[row0:row1, col0:col1]
    return Task(footprint.id, index, crop, mask, (col0, row0), heights, centroid, notes,
                warnings + list(heights.notes))


# Worker side: a worker process builds its pipeline once, when the pool starts it.
_worker_pipeline = None


def start_worker(checkpoint, device, threads) -> None:
    """Pool initializer: this worker process's torch threads and pipeline (refinement and roof network)."""
    global _worker_pipeline
    import torch

    from .pipeline import ReconstructionPipeline

    if threads:
        torch.set_num_threads(threads)
    _worker_pipeline = ReconstructionPipeline.from_checkpoints(checkpoint, device=device)


def to_block_frame(task: Task, pixel_points: np.ndarray, transform, origin) -> np.ndarray:
    """A crop's pixel-height cloud (x = col, y = -row) -> metres: CRS x, y minus the block origin, z on heights."""
    a, _, c, _, e, f = transform
    metric = metric_points(pixel_points, abs(a), task.heights)
    metric[:, 0] = c + a * (task.origin[0] + pixel_points[:, 0]) - origin[0]
    metric[:, 1] = f + e * (task.origin[1] - pixel_points[:, 1]) - origin[1]
    return metric


def reconstruct_tasks(pipeline, tasks: list[Task], settings: Settings, seed: int):
    """Clouds (pixel units, building frame of each crop) and roof heights per crop pixel (source pixels,
    what the LoD2 solid is built from) for tasks, several through the network at once."""
    output = pipeline([task.crop for task in tasks], [task.mask for task in tasks], points=settings.points,
                      seed=seed)
    return [(output.building_points(i), output.roof_heights(i, task.mask)) for i, task in enumerate(tasks)]


def block_solid(task: Task, pixel_points: np.ndarray, roof_pixels: np.ndarray, transform, origin):
    """The LoD2 solid of a crop in the block frame: footprint and roof heights in metres, like its cloud, its
    bottom where the building starts (its heights' base: OSM's min_height)."""
    from .geo.heights import metric_z
    from .lod2.solid import build_solid

    a, _, c, _, e, f = transform
    gsd = abs(a)
    roof = np.where(roof_pixels > 0, metric_z(roof_pixels, task.heights, float(pixel_points[:, 2].max())), 0.0)
    solid = build_solid(task.mask, gsd, roof_heights=roof, base=task.heights.base)  # walls start at min_height
    # crop frame (x = col * gsd, y = -row * gsd) -> block frame; the roof planes move with the vertices
    return solid.moved((a / gsd, -e / gsd), (c + a * task.origin[0] - origin[0], f + e * task.origin[1] - origin[1]))


def write_building(out: Path, task: Task, points: np.ndarray, crs, origin, settings: Settings, solid=None) -> dict:
    name = f"buildings/{task.id}.ply"
    if solid is not None and settings.mesh:  # before the record: a building with a record is done
        from .lod2.export import write_mesh
        from .lod2.solid import save_solid

        write_mesh(solid, out / f"buildings/{task.id}.glb")
        save_solid(solid, out / f"buildings/{task.id}.solid.npz")  # for readers that need its faces (Blender)
    if solid is not None and settings.cityjson:
        write_building_cityjson(out, task, solid, crs, origin)
    write_ply(out / name, points, {"height": points[:, 2]},
              comments=[f"units: metres; x, y: CRS coordinates minus the block origin {origin[0]:.3f} {origin[1]:.3f}; "
                        f"z: above the ground", f"crs: {crs_name(crs)}",
                        f"heights: base {task.heights.base:.3f} m, eave {task.heights.eave:.3f} m, "
                        f"top {task.heights.ridge:.3f} m (from {task.heights.source})"])
    entry = record(task.id, "done", task.reason, name, task.centroid, task.heights,
                   task.warnings + (list(solid.warnings) if solid is not None else []))
    write_json(out / f"buildings/{task.id}.json", {**entry, "settings": asdict(settings)})
    return entry


def run_worker_tasks(job) -> list[dict]:
    """One batch in a worker process, with the pipeline its initializer built."""
    return run_tasks(_worker_pipeline, job)


def run_tasks(pipeline, job) -> list[dict]:
    """One batch (in a worker process or inline): reconstruct, write each building, return its records."""
    tasks, settings, seed, out, transform, crs, origin = job
    out = Path(out)
    try:
        clouds = reconstruct_tasks(pipeline, tasks, settings, seed)
        pairs = list(zip(tasks, clouds))
    except Exception:  # noqa: BLE001 - retry one at a time, so one bad building fails alone
        pairs = []
        for task in tasks:
            try:
                pairs.append((task, reconstruct_tasks(pipeline, [task], settings, seed)[0]))
            except Exception as error:  # noqa: BLE001
                entry = record(task.id, "failed", f"reconstruction failed: {error}", None, task.centroid,
                               task.heights, task.warnings)
                write_json(out / f"buildings/{task.id}.json", {**entry, "settings": asdict(settings)})
                pairs.append((task, entry))
    entries = []
    for task, result in pairs:
        if isinstance(result, dict):
            entries.append(result)
            continue
        cloud, roof = result
        solid = None
        if settings.mesh or settings.cityjson:
            try:
                solid = block_solid(task, cloud, roof, transform, origin)
            except Exception as error:  # noqa: BLE001 - one building's mesh fails that building alone
                entry = record(task.id, "failed", f"mesh failed: {error}", None, task.centroid, task.heights,
                               task.warnings)
                write_json(out / f"buildings/{task.id}.json", {**entry, "settings": asdict(settings)})
                entries.append(entry)
                continue
        entries.append(write_building(out, task, to_block_frame(task, cloud, transform, origin), crs, origin,
                                      settings, solid))
    return entries


def write_json(path: Path, data) -> None:
    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(data, indent=1))


def crs_name(crs) -> str:
    if crs is None:
        return "unknown (the orthophoto carries none)"
    from pyproj import CRS

    parsed = CRS.from_user_input(crs)
    authority = parsed.to_authority()
    return ":".join(authority) if authority else parsed.name


def resumed_entry(out: Path, task: Task, settings: Settings) -> dict | None:
    path = out / f"buildings/{task.id}.json"
    try:
        entry = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if entry.get("status") != "done" or entry.get("settings") != asdict(settings):
        return None
    if not (out / entry["ply"]).is_file():
        return None
    if settings.mesh and not (out / f"buildings/{task.id}.solid.npz").is_file():
        return None  # a solid written before the batch kept its faces: build it again
    entry.pop("settings")
    return entry


def distributed() -> tuple[int, int]:
    """(rank, world size) under torchrun (RANK, WORLD_SIZE in the environment), else (0, 1)."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def run_batch(image, footprints, out, *, id_field: str | None = None, settings: Settings | None = None,
              workers: int | None = None, limit: int | None = None, device: str = "cpu", force_gsd: bool = False,
              progress=None, cancel=None, pipeline=None) -> dict:
    """Reconstruct every footprint (module docstring); returns the manifest (written only by rank 0).

    ``pipeline``: the models for work in this process (one worker or torchrun; default: built from
    ``settings.checkpoint``); worker processes build their own. ``force_gsd`` takes an orthophoto whose pixel
    size is outside the plausible range (engine.settings.check_gsd).
    """
    from .nets.checkpoints import read_checkpoint
    from .errors import Cancelled
    from .nets.device import resolve_device

    settings = settings or Settings()
    started = time.monotonic()
    out = Path(out)
    # Everything that can stop the whole run is checked before any work or any file (the settings when made).
    BatchRun(limit=limit, workers=workers, device=device, force_gsd=force_gsd)
    resolve_device(device)
    if settings.checkpoint is not None:
        read_checkpoint(settings.checkpoint)
    photo = read_orthophoto(image)
    try:
        check_gsd(photo.gsd, force_gsd)
    except SettingError as error:
        raise EngineError(f"orthophoto {image}: its pixel size {error.problem}") from None
    warnings = implausible_gsd(photo.gsd)  # the run's, in the manifest
    found = read_footprints(footprints, photo.crs, id_field)
    if not found:
        raise EngineError(f"footprints {footprints} hold no features: give a GeoJSON FeatureCollection of building "
                          f"polygons")
    if limit is not None:
        found = found[:limit]
    from shapely.geometry import box

    image_box = box(*photo.bounds)
    touching = [f for f in found if f.geometry is not None and not f.geometry.is_empty
                and f.geometry.intersects(image_box)]
    if not touching:
        raise EngineError(f"no footprint of {footprints} intersects the orthophoto {image} "
                          f"(bounds {tuple(round(v, 1) for v in photo.bounds)} in its CRS): check both cover the "
                          f"same place and the footprints' CRS")
    left, bottom, right, top = np.array([f.geometry.bounds for f in touching]).T
    origin = (float(round((left.min() + right.max()) / 2.0)), float(round((bottom.min() + top.max()) / 2.0)))

    rank, world = distributed()
    entries: dict[str, dict] = {}
    tasks: list[Task] = []
    for index, footprint in enumerate(found):
        prepared = prepare(footprint, index, photo, settings)
        if isinstance(prepared, Task):
            tasks.append(prepared)
        else:
            entries[footprint.id] = prepared
    (out / "buildings").mkdir(parents=True, exist_ok=True)
    if rank == 0:
        for leftover in (out / "buildings").glob(".*.part"):  # from workers stopped mid-write
            leftover.unlink(missing_ok=True)
    if world > 1:
        import torch.distributed as dist

        dist.barrier()  # no rank writes before the leftovers are gone
    resumed = 0
    for task in tasks:
        entry = resumed_entry(out, task, settings)
        if entry is not None:
            entries[task.id] = entry
            resumed += 1
    batches = [tasks[i:i + settings.batch_size] for i in range(0, len(tasks), settings.batch_size)]
    jobs = []
    for number, batch in enumerate(batches):
        todo = [task for task in batch if task.id not in entries]
        if number % world == rank and todo:
            jobs.append((todo, settings, settings.seed + number, str(out), photo.transform, photo.crs, origin))
    total, finished = len(tasks), len([t for t in tasks if t.id in entries])
    if progress is not None:
        progress(finished, total)
    workers = min(workers or os.cpu_count() or 1, max(len(jobs), 1))
    if world > 1:
        workers = 1  # torchrun already runs one process per share of the machine
    if workers <= 1:
        if pipeline is None and jobs:
            from .pipeline import ReconstructionPipeline

            pipeline = ReconstructionPipeline.from_checkpoints(settings.checkpoint, device=device)
        results = (run_tasks(pipeline, job) for job in jobs)
        pool = None
    else:
        import multiprocessing

        # One torch thread a worker: the workers share the cores.
        pool = multiprocessing.get_context("spawn").Pool(workers, initializer=start_worker,
                                                         initargs=(settings.checkpoint, device, 1))
        results = pool.imap_unordered(run_worker_tasks, jobs)
    try:
        for batch_entries in results:
            for entry in batch_entries:
                entries[entry["id"]] = entry
            finished += len(batch_entries)
            if progress is not None:
                progress(finished, total)
            if cancel is not None and cancel.is_set():
                raise Cancelled("batch cancelled; a re-run resumes from the buildings already written")
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
        if rank != 0:
            return {}
        for task in tasks:  # the other ranks' buildings, from their records
            entry = json.loads((out / f"buildings/{task.id}.json").read_text())
            entry.pop("settings", None)
            entries[task.id] = entry
    return write_block(out, photo, footprints, found, entries, origin, settings, resumed,
                       time.monotonic() - started, warnings)


def write_block_glb(out: Path, done: list[dict]) -> None:
    """block.glb: every done building's solid (buildings/ID.glb, block frame), a node per building and kind."""
    import trimesh

    scene = trimesh.Scene()
    for entry in done:
        part = trimesh.load(out / f"buildings/{entry['id']}.glb", force="scene")
        for name, geometry in part.geometry.items():
            scene.add_geometry(geometry, node_name=f"{entry['id']} {name}", geom_name=f"{entry['id']} {name}")
    with atomic_path(out / "block.glb") as temporary:
        temporary.write_bytes(scene.export(file_type="glb"))


def write_building_cityjson(out: Path, task: Task, solid, crs, origin) -> None:
    """buildings/ID.city.json: the building's solid in the CRS (the block frame plus the origin), its heights."""
    from .lod2.cityjson import height_attributes, reference_system_url, write_cityjson

    write_cityjson({task.id: solid}, out / f"buildings/{task.id}.city.json", reference_system=reference_system_url(crs),
                   offset=(origin[0], origin[1], 0.0), attributes={task.id: height_attributes(task.heights.as_dict())})


def write_block_cityjson(out: Path, done: list[dict]) -> None:
    """block.city.json: every done building's CityJSON (buildings/ID.city.json) in one document."""
    from .lod2.cityjson import merge_city_json, write_document

    if done:
        write_document(merge_city_json([json.loads((out / f"buildings/{entry['id']}.city.json").read_text())
                                        for entry in done]), out / "block.city.json")


def write_block(out: Path, photo, footprints, found, entries: dict, origin, settings: Settings, resumed: int,
                seconds: float, warnings=()) -> dict:
    """Merge the buildings into block.ply and block.las, write the orthophoto and the manifest (``warnings``:
    the run's plausibility warnings)."""
    import cv2

    buildings = [entries[f.id] for f in found if f.id in entries]
    clouds, indices = [], []
    for number, entry in enumerate(buildings):
        if entry["status"] == "done":
            points, _ = read_ply(out / entry["ply"])
            clouds.append(points)
            indices.append(np.full(len(points), number, np.int32))
    points = np.concatenate(clouds) if clouds else np.zeros((0, 3), np.float32)
    index = np.concatenate(indices) if indices else np.zeros(0, np.int32)
    comments = [f"units: metres; x, y: CRS coordinates minus the block origin {origin[0]:.3f} {origin[1]:.3f}; "
                f"z: above the ground", f"crs: {crs_name(photo.crs)}",
                "building: index into manifest.json's buildings"]
    write_ply(out / "block.ply", points, {"height": points[:, 2], "building": index}, comments=comments)
    write_las(out / "block.las", points, index, origin, photo.crs)
    done = [b for b in buildings if b["status"] == "done"]
    if settings.mesh and done:
        write_block_glb(out, done)
    elif settings.mesh:  # trimesh exports no empty scene; and an empty block.glb would say nothing
        warnings = [*warnings, "--mesh: no building was reconstructed, so no block.glb was written"]
    if settings.cityjson:
        write_block_cityjson(out, done)
    encoded, png = cv2.imencode(".png", cv2.cvtColor(photo.rgb, cv2.COLOR_RGB2BGR))
    with atomic_path(out / "orthophoto.png") as temporary:
        temporary.write_bytes(png.tobytes())
    counts = {status: sum(1 for b in buildings if b["status"] == status) for status in ("done", "skipped", "failed")}
    manifest = {"version": MANIFEST_VERSION, "crs": crs_name(photo.crs) if photo.crs else None,
                "crs_wkt": photo.crs, "origin": list(origin), "gsd": photo.gsd, **counts, "resumed": resumed,
                "seconds": round(seconds, 3), "image": str(Path(photo.path).resolve()),
                "footprints": str(Path(footprints).resolve()),
                "orthophoto": {"file": "orthophoto.png", "bounds": list(photo.bounds)},
                "settings": asdict(settings), "warnings": list(warnings), "buildings": buildings}
    write_json(out / "manifest.json", manifest)
    return manifest


def write_las(path: Path, points: np.ndarray, index: np.ndarray, origin, crs) -> None:
    """LAS 1.4 in CRS coordinates (millimetre steps), the CRS in the header as the WKT1 that LAS 1.4 asks for
    (OGC 01-009, GDAL's flavour), building index per point."""
    import laspy
    from laspy.vlrs.known import WktCoordinateSystemVlr

    header = laspy.LasHeader(point_format=6, version="1.4")
    header.add_extra_dim(laspy.ExtraBytesParams(name="building", type=np.int32,
                                                description="index into manifest buildings"))
    header.offsets = np.array([origin[0], origin[1], 0.0])
    header.scales = np.array([0.001, 0.001, 0.001])
    if crs is not None:
        from pyproj import CRS

        # laspy's add_crs writes pyproj's default, WKT2
        header.vlrs.append(WktCoordinateSystemVlr(CRS.from_user_input(crs).to_wkt(version="WKT1_GDAL")))
        header.global_encoding.wkt = True
    las = laspy.LasData(header)
    las.x = points[:, 0].astype(np.float64) + origin[0]
    las.y = points[:, 1].astype(np.float64) + origin[1]
    las.z = points[:, 2].astype(np.float64)
    las.building = index
    with atomic_path(path) as temporary:
        las.write(str(temporary))
