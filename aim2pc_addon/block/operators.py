"""Import City Block: every footprint over a georeferenced orthophoto, built into one collection.

The engine's batch (``engine.batch.run_batch``, with ``mesh=True`` for LoD2 solids) runs on the background
thread (``jobs``) with progress and cancel, synchronously under ``--background``; the same thread reads
back what the batch wrote: each solid from ``buildings/ID.solid.npz`` (the engine's BuildingSolid as the
batch built it, in milliseconds: building it again would need the roof network's heights, which the batch
does not keep, and the GLB has lost the planar faces) and each cloud from its PLY. The scene is built on
the main thread as one undo step (``block.scene``, georeferenced as BlenderGIS reads it). A cancelled or
failed import leaves the scene as it was (the batch's files stay in the output folder, so importing again
resumes).
"""
from __future__ import annotations

import json
import os
import traceback
from dataclasses import asdict, dataclass, field

import bpy
from bpy.props import BoolProperty, EnumProperty, FloatProperty, IntProperty, StringProperty

from ..common import bridge, deps, jobs
from ..common.errors import error_text
from ..common.heights import SOURCE_WORDS
from ..common.operators import JobOperator, announce, start_job
from ..common.paths import OUTPUT_FOLDER_RULE, output_folder
from ..common.sun import (given_sun_values, height_correction_property, sun_azimuth_property, sun_date_property,
                          sun_elevation_property, sun_time_property, sun_when)
from ..common.surface import SurfaceInputs, absolute, surface_settings
from . import scene as scene_builder
from .scene import MERGE_ABOVE

IMPORT_LABEL = "Importing city block"
REQUEST_KEY = "aim2pc_block_request"  # the collection's import settings (JSON), for Heights From Selected
OUTPUT_NAME = "aim2pc_block"
MERGE_MODES = (("AUTO", "Automatic", f"One object per building up to {MERGE_ABOVE} buildings, one joined above"),
               ("SEPARATE", "Per Building", "One object per building, named by its footprint id"),
               ("MERGED", "Joined", "One object for the whole block, with a 'building' index per face or point"))
GEOMETRIES = (("SOLID", "LoD2 Solid", "Closed LoD2 solids: planar roofs textured with the orthophoto, walls, ground"),
              ("CLOUD", "Cloud", "The reconstructed point clouds, coloured by height"),
              ("BOTH", "Both", "Solids and clouds (each cloud named '<id> cloud')"))


@dataclass(frozen=True)
class BlockRequest:
    scene_name: str
    image: str
    footprints: str
    directory: str
    id_field: str | None
    height_field: str
    levels_field: str
    eave_height: float | None
    points: int
    limit: int | None
    merge: str
    checkpoint: str | None
    geometry: str = "SOLID"
    sun_elevation: float | None = None  # degrees; None: not known (no heights from the shadows)
    sun_azimuth: float | None = None  # degrees clockwise from north; None: solved from the shadows
    skip_edge: bool = False  # leave out the footprints the orthophoto's edge cuts
    surface: dict = field(default_factory=dict)  # the engine's ndsm, dsm + dtm or lidar (common.surface)
    at_altitude: bool = False  # each building at its ground's altitude (else on a flat ground)
    sun_when: dict = field(default_factory=dict)  # the engine's sun_date or sun_time (common.sun.sun_when)
    known_heights: str | None = None  # a JSON file of the heights the user set (Heights From Selected)
    # the engine's: the shadows' heights as read ("none") or "learned"; a block stored before this field was
    # built with the learned correction (the engine's default then), so Heights From Selected keeps it
    height_correction: str = "learned"

    @property
    def solids(self) -> bool:
        return self.geometry in ("SOLID", "BOTH")

    @property
    def clouds(self) -> bool:
        return self.geometry in ("CLOUD", "BOTH")


def load_block(directory: str, manifest: dict, clouds: bool, solids: bool) -> tuple:
    """The done buildings' clouds and solids (worker thread: numpy and files only), each keyed by id."""
    read_ply = bridge.engine("core.files").read_ply
    load_solid = bridge.engine("lod2.solid").load_solid
    done = [entry for entry in manifest["buildings"] if entry["status"] == "done"]
    read_clouds = {e["id"]: read_ply(os.path.join(directory, e["ply"]))[0] for e in done} if clouds else {}
    read_solids = {e["id"]: load_solid(os.path.join(directory, "buildings", f"{e['id']}.solid.npz"))
                   for e in done} if solids else {}
    return read_clouds, read_solids


def run_block(request: BlockRequest, job: jobs.Job):
    """The worker thread's part: the engine's batch, then the clouds and solids read back; no bpy here."""
    job.detail("Loading the engine")
    deps.load_engine()
    batch = bridge.engine("batch")
    cancelled = bridge.engine("errors").Cancelled
    settings = batch.Settings(points=request.points, checkpoint=request.checkpoint, eave_height=request.eave_height,
                              fields={"height": request.height_field, "levels": request.levels_field},
                              mesh=request.solids, sun_elevation=request.sun_elevation,
                              sun_azimuth=request.sun_azimuth, skip_edge=request.skip_edge, **request.surface,
                              **request.sun_when, height_correction=request.height_correction,
                              **({"known_heights": request.known_heights} if request.known_heights else {}))
    job.detail("Reading the orthophoto and footprints")
    try:
        manifest = batch.run_batch(request.image, request.footprints, request.directory, id_field=request.id_field,
                                   settings=settings, workers=1, limit=request.limit, progress=job.progress,
                                   cancel=job.cancel_event)
    except cancelled:
        raise jobs.Cancelled() from None
    job.detail("Reading the buildings")
    return (manifest, *load_block(request.directory, manifest, request.clouds, request.solids))


def finish_block(request: BlockRequest, job: jobs.Job, kind: str, payload, report) -> bool:
    name = os.path.basename(request.footprints)
    if kind == "cancelled":
        text = (f"Import of {name} cancelled after {job.step} of {job.total} buildings; the scene is unchanged "
                f"(importing again resumes from {request.directory})")
        announce(report, "WARNING", text)
        return False
    if kind == "error":
        text = f"Import of {name} failed: {error_text(payload)}. The scene is unchanged"
        announce(report, "ERROR", text)
        return False
    target = bpy.data.scenes.get(request.scene_name)
    manifest, clouds, solids = payload
    try:
        if target is None:
            raise ValueError(f"scene '{request.scene_name}' is gone")
        built = scene_builder.build_block(target, manifest, clouds, request.directory, request.merge, solids,
                                          request.at_altitude)
        built["collection"][REQUEST_KEY] = json.dumps(asdict(request))  # what Heights From Selected runs again
    except Exception as error:  # noqa: BLE001 - the builder already removed what it made
        traceback.print_exc()
        text = f"Building the block {name} failed: {error_text(error)}. The scene is unchanged"
        announce(report, "ERROR", text)
        return False
    what = {"SOLID": "LoD2 solids", "CLOUD": "clouds", "BOTH": "solids and clouds"}[request.geometry]
    warned = sum(1 for solid in solids.values() if solid.warnings)
    flat = sum(1 for solid in solids.values() if solid.flat_fallback)
    notes = f"; {warned} solids with warnings ({flat} flat-roof fallbacks: see each object's aim2pc_warnings)" \
        if warned else ""
    text = (f"Imported {manifest['done']} buildings of {name} as {what} into '{built['collection'].name}' "
            f"({manifest['skipped']} skipped, {manifest['failed']} failed{notes}; {id_note(manifest)}"
            f"{heights_note(manifest, request.at_altitude)}) in {job.elapsed:.0f} s; files in {request.directory}")
    level = "WARNING" if manifest["failed"] else "INFO"
    announce(report, level, text)
    return True


def heights_note(manifest: dict, at_altitude: bool) -> str:
    """Where the heights came from, counted, and where the buildings stand, for the report."""
    done = [entry for entry in manifest["buildings"] if entry["status"] == "done"]
    counts: dict = {}
    for entry in done:
        source = entry.get("height_source") or "unknown"
        counts[source] = counts.get(source, 0) + 1
    note = "; heights: " + ", ".join(f"{SOURCE_WORDS.get(source, source)} ({count})"
                                     for source, count in sorted(counts.items())) if counts else ""
    if at_altitude:
        placed = sum(1 for entry in done if entry.get("base_altitude") is not None)
        note += (f"; {placed} at their ground's altitude" if placed else
                 "; no ground altitudes known (an nDSM has none: give a DSM with its Terrain, or a LiDAR cloud), "
                 "so on a flat ground")
    return note


def id_note(manifest: dict) -> str:
    """Where the objects' names came from (the batch's id choice), for the report."""
    field, source = manifest.get("id_field"), manifest.get("id_from")
    return {"given": f"named by the Id Field '{field}'",
            "detected": f"named by the footprints' '{field}' (found: each names one footprint; Id Field to choose)",
            "feature": "named by the footprints' own ids"}.get(
        source, "named by the footprints' order: no property names each one; set the Id Field")


class BlockInputs(SurfaceInputs):
    """Import City Block's inputs, shared by the operator and the panel's settings (``scene.aim2pc_block``),
    whose button passes each on."""

    image: StringProperty(name="Orthophoto", subtype="FILE_PATH",
                          description="A GeoTIFF, or a PNG/JPEG with its world file (.pgw, .jgw, .wld)")
    footprints: StringProperty(name="Footprints", subtype="FILE_PATH",
                               description="Building footprints (GeoJSON, GeoPackage, Shapefile or OpenStreetMap)")
    directory: StringProperty(name="Output Folder", subtype="DIR_PATH", default="",
                              description="Where the batch writes its files and manifest, importing again resumes "
                                          f"(empty: {OUTPUT_FOLDER_RULE.format(name=OUTPUT_NAME)})")
    id_field: StringProperty(name="Id Field", description="Footprint property naming each building (empty: the id)")
    height_field: StringProperty(name="Height Field", default="height",
                                 description="Footprint property with the building's height in metres")
    levels_field: StringProperty(name="Levels Field", default="building:levels",
                                 description="Footprint property with the number of storeys")
    eave_height: FloatProperty(name="Eave Height", default=0.0, min=0.0, unit="LENGTH",
                               description="Eave height in metres for every building (0: from attributes or "
                                           "the default)")
    points: IntProperty(name="Points", default=10000, min=16, max=200000)
    limit: IntProperty(name="Limit", default=0, min=0, description="The first N footprints only (0: all)")
    merge: EnumProperty(name="Objects", items=MERGE_MODES, default="AUTO")
    checkpoint: StringProperty(name="Checkpoint", subtype="FILE_PATH", description="Empty: the bundled model")
    geometry: EnumProperty(name="Geometry", items=GEOMETRIES, default="SOLID")
    sun_elevation: sun_elevation_property("orthophoto", "heights read from each building's shadow where neither "
                                                         "you nor its attributes give them")
    sun_azimuth: sun_azimuth_property("", "the buildings' shadows")
    sun_date: sun_date_property("orthophoto")
    sun_time: sun_time_property()
    height_correction: height_correction_property()
    skip_edge: BoolProperty(name="Skip Edge Footprints", default=False,
                            description="Leave out the footprints the orthophoto's edge cuts (off: build the part "
                                        "inside, with an 'image edge' warning on its object)")


class AIM2PC_OT_import_block(BlockInputs, JobOperator, bpy.types.Operator):
    """Reconstruct every building footprint over a georeferenced orthophoto and import the block at its true \
size and place (on a background thread)"""

    bl_idname = "aim2pc.import_block"
    bl_label = "Import City Block"
    bl_options = {"REGISTER", "UNDO"}

    def request(self, context) -> "tuple[BlockRequest | None, str]":
        image, footprints = absolute(self.image), absolute(self.footprints)
        directory = output_folder(self.directory, OUTPUT_NAME)
        checkpoint = absolute(self.checkpoint) or None
        for label, path in (("Orthophoto", image), ("Footprints", footprints)):
            if not path:
                return None, f"Choose the {label.lower()} first"
            if not os.path.isfile(path):
                return None, f"{label} not found: {path}"
        surface, problem = surface_settings(self.surface_kind, absolute(self.surface_model), absolute(self.terrain))
        when, problem = (None, problem) if surface is None else sun_when(self.sun_date, self.sun_time,
                                                                         self.sun_elevation)
        if when is None:
            return None, problem
        return BlockRequest(context.scene.name, image, footprints, directory, self.id_field.strip() or None,
                            self.height_field.strip() or "height", self.levels_field.strip() or "building:levels",
                            self.eave_height or None, int(self.points), int(self.limit) or None, self.merge,
                            checkpoint, self.geometry, *given_sun_values(self.sun_elevation, self.sun_azimuth),
                            self.skip_edge, surface, self.at_altitude, when,
                            height_correction=self.height_correction), ""

    def execute(self, context):
        return start_job(self, IMPORT_LABEL, lambda: self.request(context), run_block, finish_block,
                         lambda request: f"Importing {os.path.basename(request.footprints)} in the background")
