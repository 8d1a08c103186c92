"""Import City Block: every footprint over a georeferenced orthophoto, built into one collection.

The engine's batch (``engine.batch.run_batch``) runs on the background thread
(``jobs``) with progress and cancel, synchronously under ``--background``;
the scene is built on the main thread as one undo step (``block.scene``,
georeferenced as BlenderGIS reads it). A cancelled or failed import leaves
the scene as it was (the batch's files stay in the output folder, so
importing again resumes).
"""
from __future__ import annotations

import os
import traceback
from dataclasses import dataclass

import bpy
from bpy.props import EnumProperty, FloatProperty, IntProperty, StringProperty

from ..common import bridge, deps, jobs
from ..common.errors import error_text
from ..common.operators import JobOperator, announce, start_job
from . import scene as scene_builder
from .scene import MERGE_ABOVE

IMPORT_LABEL = "Importing city block"
MERGE_MODES = (("AUTO", "Automatic", f"One object per building up to {MERGE_ABOVE} buildings, one merged above"),
               ("SEPARATE", "Per Building", "One object per building, named by its id"),
               ("MERGED", "Merged", "One object for the whole block, with a 'building' index per point"))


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


def load_block(directory: str, manifest: dict) -> dict:
    """The done buildings' clouds (worker thread: numpy and files only), keyed by id."""
    read_ply = bridge.engine("core.files").read_ply
    clouds = {}
    for entry in manifest["buildings"]:
        if entry["status"] == "done":
            clouds[entry["id"]] = read_ply(os.path.join(directory, entry["ply"]))[0]
    return clouds


def run_block(request: BlockRequest, job: jobs.Job):
    """The worker thread's part: the engine's batch, then the clouds read back; no bpy here."""
    job.detail("Loading the engine")
    deps.load_engine()
    batch = bridge.engine("batch")
    cancelled = bridge.engine("errors").Cancelled
    settings = batch.Settings(points=request.points, checkpoint=request.checkpoint, eave_height=request.eave_height,
                              fields={"height": request.height_field, "levels": request.levels_field})
    job.detail("Reading the orthophoto and footprints")
    try:
        manifest = batch.run_batch(request.image, request.footprints, request.directory, id_field=request.id_field,
                                   settings=settings, workers=1, limit=request.limit, progress=job.progress,
                                   cancel=job.cancel_event)
    except cancelled:
        raise jobs.Cancelled() from None
    job.detail("Reading the clouds")
    return manifest, load_block(request.directory, manifest)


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
    manifest, clouds = payload
    try:
        if target is None:
            raise ValueError(f"scene '{request.scene_name}' is gone")
        built = scene_builder.build_block(target, manifest, clouds, request.directory, request.merge)
    except Exception as error:  # noqa: BLE001 - the builder already removed what it made
        traceback.print_exc()
        text = f"Building the block {name} failed: {error_text(error)}. The scene is unchanged"
        announce(report, "ERROR", text)
        return False
    text = (f"Imported {manifest['done']} buildings of {name} into '{built['collection'].name}' "
            f"({manifest['skipped']} skipped, {manifest['failed']} failed: see {request.directory}/manifest.json) "
            f"in {job.elapsed:.0f} s")
    level = "WARNING" if manifest["failed"] else "INFO"
    announce(report, level, text)
    return True


def absolute(path: str) -> str:
    return os.path.normpath(bpy.path.abspath(path.strip())) if path.strip() else ""


class AIM2PC_OT_import_block(JobOperator, bpy.types.Operator):
    """Reconstruct every building footprint over a georeferenced orthophoto and import the block at its true \
size and place (on a background thread)"""

    bl_idname = "aim2pc.import_block"
    bl_label = "Import City Block"
    bl_options = {"REGISTER", "UNDO"}

    image: StringProperty(name="Orthophoto", subtype="FILE_PATH",
                          description="A GeoTIFF, or a PNG/JPEG with its world file (.pgw, .jgw, .wld)")
    footprints: StringProperty(name="Footprints", subtype="FILE_PATH", description="Building footprints (GeoJSON)")
    directory: StringProperty(name="Output Folder", subtype="DIR_PATH", default="//aim2pc_block/",
                              description="Where the batch writes its clouds and manifest (importing again resumes)")
    id_field: StringProperty(name="Id Field", description="Footprint property naming each building (empty: the id)")
    height_field: StringProperty(name="Height Field", default="height")
    levels_field: StringProperty(name="Levels Field", default="building:levels")
    eave_height: FloatProperty(name="Eave Height", default=0.0, min=0.0, unit="LENGTH",
                               description="Eave height in metres for every building (0: from attributes or "
                                           "the default)")
    points: IntProperty(name="Points", default=10000, min=16, max=200000)
    limit: IntProperty(name="Limit", default=0, min=0, description="The first N footprints only (0: all)")
    merge: EnumProperty(name="Objects", items=MERGE_MODES, default="AUTO")
    checkpoint: StringProperty(name="Checkpoint", subtype="FILE_PATH", description="Empty: the bundled model")

    def request(self, context) -> "tuple[BlockRequest | None, str]":
        image, footprints, directory = absolute(self.image), absolute(self.footprints), absolute(self.directory)
        checkpoint = absolute(self.checkpoint) or None
        for label, path in (("Orthophoto", image), ("Footprints", footprints)):
            if not path:
                return None, f"Choose the {label.lower()} first"
            if not os.path.isfile(path):
                return None, f"{label} not found: {path}"
        if not os.path.isabs(directory):
            return None, "Save the .blend file first, or give an absolute output folder"
        return BlockRequest(context.scene.name, image, footprints, directory, self.id_field.strip() or None,
                            self.height_field.strip() or "height", self.levels_field.strip() or "building:levels",
                            self.eave_height or None, int(self.points), int(self.limit) or None, self.merge,
                            checkpoint), ""

    def execute(self, context):
        return start_job(self, IMPORT_LABEL, lambda: self.request(context), run_block, finish_block,
                         lambda request: f"Importing {os.path.basename(request.footprints)} in the background")
