"""City blocks: every footprint over a georeferenced orthophoto reconstructed in metres, in one run.

``run_batch(image, footprints, out, ...)`` cuts each footprint's crop with a
margin (as the training crops have), rasterises the footprint as its mask,
reconstructs the crops several at a time (a ``ReconstructionPipeline`` call)
in worker processes, maps each cloud onto its metric heights
(``engine.heights.rule``) and writes, each file atomically:

- ``OUT/buildings/ID.ply``: x, y in the image's CRS minus the block's origin, z above the ground (metres);
- ``OUT/buildings/ID.json``: the building's record (what resume reads), written after its files, with
  their sizes and sha256;
- ``OUT/block.ply`` (local coordinates, a ``building`` index per point) and ``OUT/block.las`` (CRS
  coordinates, the CRS in its header, a ``building`` extra dimension);
- with ``--mesh``: ``OUT/buildings/ID.glb`` and ``OUT/block.glb`` (the solids, block frame, +Y up as glTF is);
- with ``--cityjson``: ``OUT/buildings/ID.city.json`` and ``OUT/block.city.json`` (CityJSON 2.0 in the CRS);
- ``OUT/orthophoto.png``: the 8-bit RGB the network saw, for the Blender import;
- ``OUT/manifest.json``: the run (docs/city-blocks.md).

Stage, then commit: a run writes its buildings and block files into
``OUT/.staging`` and moves them into OUT only at its end (the manifest last),
removing the files of buildings it did not do; the output folder is checked
writable before any work. A run that did no building, or that did fewer than
the earlier run in OUT because some failed, commits nothing: it ends with an
EngineError naming the first failure and OUT stays as it was (its staged
buildings stay too, for the next run to resume).

A re-run skips the buildings whose record (staged or in OUT) says done with the
same settings in the same batch (a batch's noise is drawn together, so a
building's cloud depends on its batch-mates) and whose files still match the
record's sizes and checksums; anything else is redone, so an interrupted run
(Ctrl-C, SIGTERM, SIGKILL) loses only the buildings in flight and its resumed
result equals an uninterrupted run's. Under ``torchrun`` each rank takes every
WORLD-th batch of the same deterministic list and rank 0 merges; batches, seeds
and so results are those of a single process.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import sys
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .errors import EngineError
from .geo.footprints import clean_polygon, rasterise, read_footprints
from .heights.rule import Heights, building_heights, metric_points, roof_half_span
from .geo.orthophoto import read_orthophoto
from .core.files import (STAGING_PREFIX, atomic_path, check_output_folder, file_facts, matches, move_file, move_files,
                         read_ply, write_ply)
from .settings import MARGIN_SHARE, BatchRun, SettingError, check_gsd, implausible_gsd
from .settings import BatchSettings as Settings  # what a building's result depends on

MIN_PIXELS = 64  # a footprint smaller than this many pixels is too small to reconstruct
PLAUSIBLE_AREA = (10.0, 10000.0)  # square metres: footprints outside are built but warned of
MANIFEST_VERSION = 2  # 2: a building's record has its files' sizes and sha256 and its batch; older ones are redone
RUN_FIELDS = ("version", "settings", "batch")  # what a building's record holds beyond its manifest entry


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
           warnings=(), files: dict | None = None) -> dict:
    return {"id": building_id, "status": status, "reason": reason, "ply": ply,
            "centroid": list(centroid) if centroid is not None else None,
            "base_height": heights.base if heights else None,
            "eave_height": heights.eave if heights else None, "top_height": heights.ridge if heights else None,
            "height_source": heights.source if heights else None,
            "eave_sigma": heights.eave_sigma if heights else None, "top_sigma": heights.top_sigma if heights else None,
            "height_reason": heights.reason if heights else None,
            "height_cues": heights.cues if heights else None,
            "roof_shape": heights.roof_shape if heights else None, "warnings": list(warnings), "files": files}


def window(low, high, margin: float, shape) -> tuple:
    """(col0, row0, col1, row1): the pixel bounds ``low``..``high`` (col, row) grown by ``margin`` pixels,
    clipped to an image of ``shape``."""
    height, width = shape[:2]
    return (max(int(math.floor(low[0] - margin)), 0), max(int(math.floor(low[1] - margin)), 0),
            min(int(math.ceil(high[0] + margin)), width), min(int(math.ceil(high[1] + margin)), height))


def window_mask(polygon, photo, window) -> np.ndarray:
    """The footprint's mask in the orthophoto's window (col0, row0, col1, row1), rasterised over the
    polygon's own bounds only: a shadow's or a lean's window is mostly ground."""
    col0, row0, col1, row1 = window
    found = np.zeros((row1 - row0, col1 - col0), dtype=bool)
    pixels = photo.to_pixels(np.asarray(polygon.exterior.coords)[:, :2])
    low = np.maximum(np.floor(pixels.min(axis=0)).astype(int), (col0, row0))
    high = np.minimum(np.ceil(pixels.max(axis=0)).astype(int), (col1, row1))
    if (high > low).all():
        found[low[1] - row0:high[1] - row0, low[0] - col0:high[0] - col0] = rasterise(
            polygon, photo.to_pixels, tuple(low), (high[1] - low[1], high[0] - low[0]))
    return found


class Footprints:
    """The run's footprints, to find the other buildings in one building's shadow window: a shadow that runs
    into a neighbour ends on its lit roof (engine.heights.shadows.read_shadow's ``others``)."""

    def __init__(self, found):
        from shapely import STRtree

        self.polygons = {index: polygon for index, footprint in enumerate(found)
                         if (polygon := clean_polygon(footprint.geometry)[0]) is not None}
        self.indices = list(self.polygons)
        self.tree = STRtree([self.polygons[index] for index in self.indices])

    def others(self, index: int, photo, window) -> np.ndarray:
        """Where the footprints but ``index``'s lie in the orthophoto's window (col0, row0, col1, row1)."""
        from shapely.geometry import box

        col0, row0, col1, row1 = window
        a, _, c, _, e, f = photo.transform
        area = box(min(c + a * col0, c + a * col1), min(f + e * row0, f + e * row1),
                   max(c + a * col0, c + a * col1), max(f + e * row0, f + e * row1))
        found = np.zeros((row1 - row0, col1 - col0), dtype=bool)
        for position in self.tree.query(area):
            other = self.indices[int(position)]
            if other != index:
                found |= window_mask(self.polygons[other], photo, window)
        return found


def prepare(footprint, index: int, photo, settings: Settings, sun=None, image_reason: str | None = None,
            footprints: Footprints | None = None, view=None):
    """A Task, or the record of a footprint that cannot be reconstructed (skipped or failed) and why. With
    ``sun`` (an ``engine.heights.shadows.Sun``), the image's shadow is read for its heights, with the other
    ``footprints`` where given, and with ``view`` (an ``engine.heights.lean.View`` whose angle is known) the roof's
    lean too; ``image_reason``: why the image was not consulted (the rule's record)."""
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
    col0, row0, col1, row1 = window(low, high, margin, photo.rgb.shape)
    mask = rasterise(polygon, photo.to_pixels, (col0, row0), (row1 - row0, col1 - col0))
    if mask.sum() < MIN_PIXELS:
        return record(footprint.id, "skipped", f"too small to reconstruct ({int(mask.sum())} pixels, at least "
                      f"{MIN_PIXELS})", centroid=centroid, warnings=warnings)
    bounds, half_span = (low[0], low[1], high[0], high[1]), roof_half_span(mask, photo.gsd)
    lean = lean_reading(polygon, photo, bounds, view) if sun and view is not None else None
    reading = shadow_reading(polygon, photo, bounds, margin, sun, footprints, index,
                             lean.offset_m if lean is not None else None,
                             settings.height_correction == "learned") if sun else None
    if lean is not None:
        from .heights.lean import combine_cues, lean_eave

        reading = combine_cues(reading, lean_eave(lean, view), half_span)
    try:
        heights = building_heights(half_span, settings.eave_height, settings.ridge_height,
                                   settings.storeys, footprint.attributes, settings.fields, reading, image_reason)
    except EngineError as error:
        return record(footprint.id, "failed", str(error), centroid=centroid, warnings=warnings)
    crop = photo.rgb[row0:row1, col0:col1]
    return Task(footprint.id, index, crop, mask, (col0, row0), heights, centroid, notes,
                warnings + list(heights.notes))


def shadow_reading(polygon, photo, bounds_px, margin: float, sun, footprints: Footprints | None = None,
                   index: int = -1, lean_m=None, corrected: bool = False):
    """What the building's shadow says (``engine.heights.shadows.read_shadow``), read in a window of the
    orthophoto that reaches past the crop on the shadow's side, with the run's other ``footprints`` there
    (all but footprint ``index``) where given, past the roof's ``lean_m`` where read; ``corrected``: moved
    by the learned correction (``engine.heights.correction``)."""
    from .heights.shadows import read_shadow, reading_window

    window = reading_window(bounds_px, sun, photo.gsd, margin, photo.rgb.shape)
    col0, row0, col1, row1 = window
    mask, crop = window_mask(polygon, photo, window), photo.rgb[row0:row1, col0:col1]
    reading = read_shadow(crop, mask, photo.gsd, sun, footprints.others(index, photo, window) if footprints else None,
                          lean_m)
    if corrected:
        from .heights.correction import bundled_correction

        reading = bundled_correction().apply(reading, crop, mask, photo.gsd, sun, lean_m=lean_m)
    return reading


def lean_reading(polygon, photo, bounds_px, view, margin_m: float = 2.0):
    """How far the building's roof outline sits off its footprint along the view's lean
    (``engine.heights.lean.read_lean``), read in a window that holds the lean of the tallest building read."""
    from .heights.lean import COMPARED_M, TALLEST_LEAN_M, read_lean

    reach = max(TALLEST_LEAN_M * math.tan(math.radians(view.off_nadir_deg or 0.0)), COMPARED_M) + margin_m
    around = window(np.asarray(bounds_px[:2]), np.asarray(bounds_px[2:]), reach / photo.gsd, photo.rgb.shape)
    col0, row0, col1, row1 = around
    return read_lean(photo.rgb[row0:row1, col0:col1], window_mask(polygon, photo, around), photo.gsd, view)


def sample_crops(photo, found, margin_m: float, count: int):
    """The first ``count`` footprints wholly in the image: (index, polygon, pixel bounds, crop, mask), each crop
    the footprint's bounds grown by ``margin_m``."""
    from shapely.geometry import box

    image_box = box(*photo.bounds)
    sample = []
    for index, footprint in enumerate(found):
        if len(sample) == count:
            break
        polygon, _ = clean_polygon(footprint.geometry)
        if polygon is None or not image_box.contains(polygon):
            continue
        pixels = photo.to_pixels(np.asarray(polygon.exterior.coords)[:, :2])
        low, high = pixels.min(axis=0), pixels.max(axis=0)
        around = window(low, high, margin_m / photo.gsd, photo.rgb.shape)
        col0, row0, col1, row1 = around
        sample.append((index, polygon, (low[0], low[1], high[0], high[1]), photo.rgb[row0:row1, col0:col1],
                       window_mask(polygon, photo, around)))
    return sample


SUN_SAMPLE = 16  # footprints whose shadows the sun's azimuth is solved from (the first ones in the image)
SUN_MARGIN_M = 15.0  # ground around each of them that the azimuth is solved on


def batch_sun(photo, found, settings: Settings) -> tuple:
    """The sun for the image's heights and the rule's record: (Sun or None, the manifest's ``sun``, why
    the image gives no heights or None). The elevation from the user, the time or the image's metadata
    (``engine.heights.sun.given_sun``); the azimuth too, or solved from the shadows of the first footprints in the
    image (``engine.heights.shadows.image_sun``)."""
    from shapely.geometry import box

    from .heights.shadows import image_sun
    from .heights.sun import given_sun

    if settings.heights == "default":
        return None, {"heights": "default", "why": "--heights default"}, None
    left, bottom, right, top = photo.bounds
    given = given_sun(settings, photo.crs, ((left + right) / 2.0, (bottom + top) / 2.0), photo.metadata)
    solving = given["elevation_deg"] is not None and given["azimuth_deg"] is None
    sample = sample_crops(photo, found, SUN_MARGIN_M, SUN_SAMPLE) if solving else []
    crops, masks = [item[3] for item in sample], [item[4] for item in sample]
    sun, facts, reason = image_sun(given, crops, masks, [photo.gsd] * len(crops))
    return sun, {"heights": "image" if sun else "default", **facts, **({"why": reason} if reason else {})}, reason


VIEW_SAMPLE = 16  # footprints whose leans the view's azimuth and angle are solved from
VIEW_REACH_M = 8.0  # the longest lean looked for when solving the azimuth (a 20 m building at 22° off nadir)


def batch_view(photo, found, settings: Settings, sun, footprints: Footprints | None) -> tuple:
    """The view for reading heights from the roofs' lean, and the manifest's ``view``: (View or None, facts).
    Its azimuth and off-nadir angle from the user or the image's metadata (``engine.heights.lean.given_view``);
    the azimuth else solved from the first footprints' leans, the angle from their leans against their
    shadows' eaves. Read only where the image gives heights (``sun``: the shadows are the lean's scale)."""
    from .heights.lean import View, given_view, read_lean, solve_off_nadir, solve_view_azimuth

    if sun is None:
        return None, {"why": "no heights are read from the image"}
    facts = given_view(settings, photo.metadata)
    sample = []
    if facts["azimuth_deg"] is None or facts["off_nadir_deg"] is None:
        sample = sample_crops(photo, found, VIEW_REACH_M + 2.0, VIEW_SAMPLE)
    if facts["azimuth_deg"] is None:
        fit = solve_view_azimuth([item[3] for item in sample], [item[4] for item in sample],
                                 [photo.gsd] * len(sample), VIEW_REACH_M)
        facts.update(azimuth_evidence=round(fit.evidence, 3), azimuth_buildings=fit.buildings)
        if fit.azimuth_deg is None:
            return None, {**facts, "why": fit.reason}
        facts.update(azimuth_deg=round(fit.azimuth_deg, 2), azimuth_from="image")
    if facts["off_nadir_deg"] is None:
        view = View(float(facts["azimuth_deg"]))
        leans = [read_lean(crop, mask, photo.gsd, view) for _, _, _, crop, mask in sample]
        shadows = [shadow_reading(polygon, photo, bounds, 0.0, sun, footprints, index, lean.offset_m)
                   for (index, polygon, bounds, _, _), lean in zip(sample, leans)]
        angle, why = solve_off_nadir(leans, [s.eave if s.reason is None else None for s in shadows])
        if angle is None:
            return None, {**facts, "why": why}
        facts.update(off_nadir_deg=round(angle, 2), off_nadir_from="image",
                     off_nadir_buildings=sum(s.reason is None and lean.offset_m is not None
                                             for s, lean in zip(shadows, leans)))
    return View(float(facts["azimuth_deg"]), float(facts["off_nadir_deg"])), facts


# Worker side: a worker process builds its pipeline once, when the pool starts it.
_worker_pipeline = None


def start_worker(checkpoint, device, threads, parent: int) -> None:
    """Pool initializer: this worker process's signals, torch threads and pipeline (refinement and roof
    network). Ctrl-C reaches the whole process group: the parent alone handles it (one line), stopping the
    pool. A worker ends with the parent, which SIGKILL or SIGTERM end before it can stop the pool."""
    global _worker_pipeline
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the parent died before prctl
        os._exit(1)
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
    from .heights.rule import roof_metres
    from .lod2.solid import build_solid

    a, _, c, _, e, f = transform
    gsd = abs(a)
    roof = roof_metres(roof_pixels, task.heights, float(pixel_points[:, 2].max()))
    solid = build_solid(task.mask, gsd, roof_heights=roof, base=task.heights.base)  # walls start at min_height
    # crop frame (x = col * gsd, y = -row * gsd) -> block frame; the roof planes move with the vertices
    return solid.moved((a / gsd, -e / gsd), (c + a * task.origin[0] - origin[0], f + e * task.origin[1] - origin[1]))


def write_record(root: Path, entry: dict, settings: Settings, plan: dict) -> dict:
    """A building's record (in OUT or its staging folder), written after its files; returns the entry."""
    write_json(root / f"buildings/{entry['id']}.json",
               {**entry, "version": MANIFEST_VERSION, "settings": asdict(settings), "batch": plan})
    return entry


def write_building(root: Path, task: Task, points: np.ndarray, crs, origin, settings: Settings, plan: dict,
                   solid=None) -> dict:
    name = f"buildings/{task.id}.ply"
    names = [name]
    if solid is not None and settings.mesh:
        from .lod2.export import write_mesh
        from .lod2.solid import save_solid

        names += [f"buildings/{task.id}.glb", f"buildings/{task.id}.solid.npz"]
        write_mesh(solid, root / names[-2])
        save_solid(solid, root / names[-1])  # for readers that need its faces (Blender)
    if solid is not None and settings.cityjson:
        names.append(f"buildings/{task.id}.city.json")
        write_building_cityjson(root / names[-1], task, solid, crs, origin)
    write_ply(root / name, points, {"height": points[:, 2]},
              comments=[f"units: metres; x, y: CRS coordinates minus the block origin {origin[0]:.3f} {origin[1]:.3f}; "
                        f"z: above the ground", f"crs: {crs_name(crs)}",
                        f"heights: base {task.heights.base:.3f} m, eave {task.heights.eave:.3f} m, "
                        f"top {task.heights.ridge:.3f} m (from {task.heights.source})"])
    files = {written: file_facts(root / written) for written in names}
    warnings = task.warnings + (list(solid.warnings) if solid is not None else [])
    return write_record(root, record(task.id, "done", task.reason, name, task.centroid, task.heights, warnings,
                                     files), settings, plan)


def run_worker_tasks(job) -> list[dict]:
    """One batch in a worker process, with the pipeline its initializer built."""
    return run_tasks(_worker_pipeline, job)


def run_tasks(pipeline, job) -> list[dict]:
    """One batch (in a worker process or inline): reconstruct it whole (its noise is drawn together), write
    each building of ``todo`` (the others were resumed) into the staging folder, return their records."""
    batch, todo, settings, plan, stage, transform, crs, origin = job
    stage = Path(stage)
    try:
        clouds = reconstruct_tasks(pipeline, batch, settings, plan["seed"])
        pairs = [(task, cloud) for task, cloud in zip(batch, clouds) if task.id in todo]
    except Exception:  # noqa: BLE001 - retry one at a time, so one bad building fails alone
        pairs = []
        for task in (task for task in batch if task.id in todo):
            try:
                pairs.append((task, reconstruct_tasks(pipeline, [task], settings, plan["seed"])[0]))
            except Exception as error:  # noqa: BLE001
                entry = record(task.id, "failed", f"reconstruction failed: {error}", None, task.centroid,
                               task.heights, task.warnings)
                pairs.append((task, write_record(stage, entry, settings, plan)))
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
                entries.append(write_record(stage, entry, settings, plan))
                continue
        entries.append(write_building(stage, task, to_block_frame(task, cloud, transform, origin), crs, origin,
                                      settings, plan, solid))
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


def stored_entry(root: Path, building_id: str, settings: Settings, plan: dict) -> dict | None:
    """A building's record in ``root`` (OUT or its staging folder), without the run's fields, if it is of
    this version and was made with these settings in this batch; else None."""
    try:
        entry = json.loads((root / f"buildings/{building_id}.json").read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(entry, dict) or entry.get("version") != MANIFEST_VERSION \
            or entry.get("settings") != asdict(settings) or entry.get("batch") != plan:
        return None
    for name in RUN_FIELDS:
        entry.pop(name)
    return entry


def resumed_entry(roots, building_id: str, settings: Settings, plan: dict):
    """(entry, root) of the first of ``roots`` holding a done record of the building (stored_entry) whose
    files still have the record's sizes and sha256; None if none does."""
    for root in roots:
        entry = stored_entry(root, building_id, settings, plan)
        if entry is not None and entry["status"] == "done" and entry.get("files") \
                and all(matches(root / name, facts) for name, facts in entry["files"].items()):
            return entry, root
    return None


def remove_leftovers(out: Path, stage: Path) -> None:
    """What a stopped run left: temporaries of files in writing, and staged block files (a run stopped during
    its commit); its staged buildings stay, for this run to resume."""
    for folder in (out / "buildings", stage / "buildings"):
        for leftover in folder.glob(".*.part"):
            leftover.unlink(missing_ok=True)
    for leftover in stage.glob("*"):
        if leftover.is_file():
            leftover.unlink()


@contextmanager
def sigint_ignored():
    """Ctrl-C ignored while the pool starts its workers, which inherit that until start_worker ignores it
    for good (a worker hit while importing would print a traceback); signals can only be set on the main
    thread."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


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
    check_output_folder(out)
    touching = [f for f in found if f.geometry is not None and not f.geometry.is_empty
                and f.geometry.intersects(image_box)]
    if not touching:
        raise EngineError(f"no footprint of {footprints} intersects the orthophoto {image} "
                          f"(bounds {tuple(round(v, 1) for v in photo.bounds)} in its CRS): check both cover the "
                          f"same place and the footprints' CRS")
    left, bottom, right, top = np.array([f.geometry.bounds for f in touching]).T
    origin = (float(round((left.min() + right.max()) / 2.0)), float(round((bottom.min() + top.max()) / 2.0)))

    sun, sun_facts, image_reason = batch_sun(photo, found, settings)
    rank, world = distributed()
    entries: dict[str, dict] = {}
    tasks: list[Task] = []
    footprints_around = Footprints(found) if sun else None
    view, view_facts = batch_view(photo, found, settings, sun, footprints_around)
    for index, footprint in enumerate(found):
        prepared = prepare(footprint, index, photo, settings, sun, image_reason, footprints_around, view)
        if isinstance(prepared, Task):
            tasks.append(prepared)
        else:
            entries[footprint.id] = prepared
    stage = out / STAGING_PREFIX
    if rank == 0:
        remove_leftovers(out, stage)
    if world > 1:
        import torch.distributed as dist

        dist.barrier()  # no rank writes before the leftovers are gone
    resumed, jobs, plans, roots = 0, [], {}, {}
    for number, start in enumerate(range(0, len(tasks), settings.batch_size)):
        batch = tasks[start:start + settings.batch_size]
        plan = {"seed": settings.seed + number, "ids": [task.id for task in batch]}
        for task in batch:
            plans[task.id] = plan
            found_entry = resumed_entry((stage, out), task.id, settings, plan)
            if found_entry is not None:
                entries[task.id], roots[task.id] = found_entry
                resumed += 1
        todo = [task.id for task in batch if task.id not in roots]
        if number % world == rank and todo:
            jobs.append((batch, todo, settings, plan, str(stage), photo.transform, photo.crs, origin))
    total, finished = len(tasks), resumed
    if progress is not None:
        progress(finished, total)
    requested = workers or os.cpu_count() or 1
    workers = min(requested, max(len(jobs), 1))
    if world > 1:
        requested = workers = 1  # torchrun already runs one process per share of the machine
    threads = None
    if workers <= 1:
        if pipeline is None and jobs:
            from .pipeline import ReconstructionPipeline

            pipeline = ReconstructionPipeline.from_checkpoints(settings.checkpoint, device=device)
        if requested > 1 and jobs:
            # Fewer batches left than workers (a resumed run): reconstructed here, with a worker's one thread,
            # since sums over other thread counts give other last digits.
            import torch

            threads = torch.get_num_threads()
            torch.set_num_threads(1)
        results = (run_tasks(pipeline, job) for job in jobs)
        pool = None
    else:
        import multiprocessing

        # One torch thread a worker: the workers share the cores.
        with sigint_ignored():
            pool = multiprocessing.get_context("spawn").Pool(workers, initializer=start_worker,
                                                             initargs=(settings.checkpoint, device, 1, os.getpid()))
        results = pool.imap_unordered(run_worker_tasks, jobs)
    try:
        for batch_entries in results:
            for entry in batch_entries:
                entries[entry["id"]], roots[entry["id"]] = entry, stage
            finished += len(batch_entries)
            if progress is not None:
                progress(finished, total)
            if cancel is not None and cancel.is_set():
                raise Cancelled("batch cancelled; a re-run resumes from the buildings already written")
    finally:
        if pool is not None:
            pool.terminate()
            pool.join()
        if threads is not None:
            import torch

            torch.set_num_threads(threads)
    if world > 1:
        import torch.distributed as dist

        dist.barrier()
        if rank != 0:
            return {}
        for task in tasks:  # the other ranks' buildings, from their records
            if task.id not in roots:
                found_entry = resumed_entry((stage, out), task.id, settings, plans[task.id])
                if found_entry is None:  # failed on another rank
                    found_entry = stored_entry(stage, task.id, settings, plans[task.id]), stage
                entries[task.id], roots[task.id] = found_entry
    buildings = [entries[f.id] for f in found if f.id in entries]
    check_commit(out, footprints, buildings)
    manifest = write_block(stage, photo, footprints, buildings, roots, origin, settings, resumed,
                           time.monotonic() - started, warnings, sun_facts, view_facts)
    commit(out, stage, buildings, roots)
    return manifest


def check_commit(out: Path, footprints, buildings: list[dict]) -> None:
    """Refuse a run that would replace OUT's block by an empty one or by one that lost buildings to errors
    (module docstring): one line, with the first failure (or skip) and what to do."""
    failed = [entry for entry in buildings if entry["status"] == "failed"]
    done = sum(entry["status"] == "done" for entry in buildings)
    first = (failed or [entry for entry in buildings if entry["status"] == "skipped"] or [None])[0]
    why = f" (first: {first['id']}: {first['reason']})" if first else ""
    if not done:
        raise EngineError(f"no building of {footprints} was reconstructed: {len(failed)} failed, "
                          f"{len(buildings) - len(failed)} skipped{why}; nothing written to {out}")
    try:
        earlier = int(json.loads((out / "manifest.json").read_text())["done"])
    except (OSError, ValueError, TypeError, KeyError):
        earlier = 0
    if failed and earlier > done:
        raise EngineError(f"kept the earlier run in {out} ({earlier} buildings done): this run did {done} and "
                          f"{len(failed)} failed{why}; fix that, or remove {out / 'manifest.json'} to write this "
                          f"run's block instead (a re-run resumes its buildings)")


def commit(out: Path, stage: Path, buildings: list[dict], roots: dict) -> None:
    """Put the staged run in place of OUT's: for each building done in this run, OUT's old record goes, its
    files move into OUT/buildings, then its record (so a record in OUT always matches its files); the files
    of buildings not done in this run go; then the block files move, the manifest last. Each move is atomic:
    a run stopped here leaves every file whole, and the next run completes it."""
    kept = set()
    (out / "buildings").mkdir(parents=True, exist_ok=True)
    for entry in buildings:
        if entry["status"] == "done":
            record_name = f"buildings/{entry['id']}.json"
            kept.update([*entry["files"], record_name])
            if roots[entry["id"]] == stage:
                (out / record_name).unlink(missing_ok=True)
                for name in [*entry["files"], record_name]:
                    move_file(stage / name, out / name)
    for path in (out / "buildings").iterdir():
        if path.is_file() and f"buildings/{path.name}" not in kept:
            path.unlink()
    for name in ("block.glb", "block.city.json"):  # an earlier run's, with --mesh or --cityjson
        if not (stage / name).exists():
            (out / name).unlink(missing_ok=True)
    move_files(stage, out, last=["manifest.json"])
    shutil.rmtree(stage)


def write_block_glb(path: Path, parts: dict) -> None:
    """block.glb: every done building's solid (id -> its buildings/ID.glb, block frame), a node per building
    and kind."""
    import trimesh

    scene = trimesh.Scene()
    for building_id, glb in parts.items():
        part = trimesh.load(glb, force="scene")
        for name, geometry in part.geometry.items():
            scene.add_geometry(geometry, node_name=f"{building_id} {name}", geom_name=f"{building_id} {name}")
    with atomic_path(path) as temporary:
        temporary.write_bytes(scene.export(file_type="glb"))


def write_building_cityjson(path: Path, task: Task, solid, crs, origin) -> None:
    """buildings/ID.city.json: the building's solid in the CRS (the block frame plus the origin), its heights."""
    from .lod2.cityjson import height_attributes, reference_system_url, write_cityjson

    write_cityjson({task.id: solid}, path, reference_system=reference_system_url(crs),
                   offset=(origin[0], origin[1], 0.0), attributes={task.id: height_attributes(task.heights.as_dict())})


def write_block_cityjson(path: Path, parts: list[Path]) -> None:
    """block.city.json: every done building's CityJSON (its buildings/ID.city.json) in one document."""
    from .lod2.cityjson import merge_city_json, write_document

    write_document(merge_city_json([json.loads(part.read_text()) for part in parts]), path)


def write_block(folder: Path, photo, footprints, buildings: list[dict], roots: dict, origin, settings: Settings,
                resumed: int, seconds: float, warnings=(), sun: dict | None = None, view: dict | None = None) -> dict:
    """Merge the done buildings (each in its root: OUT or the staging folder) into block.ply and block.las,
    and write them, the orthophoto and the manifest (with ``warnings``, the run's plausibility warnings)
    into ``folder``; ``sun`` and ``view``: the sun the heights were read under and the view the leans were
    read in, and how each was found (``batch_sun``, ``batch_view``)."""
    import cv2

    done = [entry for entry in buildings if entry["status"] == "done"]
    clouds, indices = [], []
    for number, entry in enumerate(buildings):
        if entry["status"] == "done":
            points, _ = read_ply(roots[entry["id"]] / entry["ply"])
            clouds.append(points)
            indices.append(np.full(len(points), number, np.int32))
    points = np.concatenate(clouds)
    index = np.concatenate(indices)
    comments = [f"units: metres; x, y: CRS coordinates minus the block origin {origin[0]:.3f} {origin[1]:.3f}; "
                f"z: above the ground", f"crs: {crs_name(photo.crs)}",
                "building: index into manifest.json's buildings"]
    write_ply(folder / "block.ply", points, {"height": points[:, 2], "building": index}, comments=comments)
    write_las(folder / "block.las", points, index, origin, photo.crs)
    if settings.mesh:
        write_block_glb(folder / "block.glb",
                        {entry["id"]: roots[entry["id"]] / f"buildings/{entry['id']}.glb" for entry in done})
    if settings.cityjson:
        write_block_cityjson(folder / "block.city.json",
                             [roots[entry["id"]] / f"buildings/{entry['id']}.city.json" for entry in done])
    encoded, png = cv2.imencode(".png", cv2.cvtColor(photo.rgb, cv2.COLOR_RGB2BGR))
    with atomic_path(folder / "orthophoto.png") as temporary:
        temporary.write_bytes(png.tobytes())
    counts = {status: sum(1 for b in buildings if b["status"] == status) for status in ("done", "skipped", "failed")}
    manifest = {"version": MANIFEST_VERSION, "crs": crs_name(photo.crs) if photo.crs else None,
                "crs_wkt": photo.crs, "origin": list(origin), "gsd": photo.gsd, **counts, "resumed": resumed,
                "seconds": round(seconds, 3), "image": str(Path(photo.path).resolve()),
                "footprints": str(Path(footprints).resolve()),
                "orthophoto": {"file": "orthophoto.png", "bounds": list(photo.bounds)},
                "settings": asdict(settings), "warnings": list(warnings), "sun": sun, "view": view,
                "buildings": buildings}
    write_json(folder / "manifest.json", manifest)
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
