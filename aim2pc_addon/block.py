"""Import City Block: every footprint over a georeferenced orthophoto, built into one collection.

The engine's batch (``engine.batch.run_batch``) runs on the background thread
(``jobs``) with progress and cancel, synchronously under ``--background``;
the scene is built on the main thread as one undo step. The scene is
georeferenced as BlenderGIS does it: scene custom properties ``SRID``,
``crs x`` and ``crs y`` hold the CRS and the scene origin in metres, and every
object stands at its CRS coordinates minus that origin. A scene that already
has an origin in the same CRS keeps it; one in another CRS is refused.
A cancelled or failed import leaves the scene as it was (the batch's files
stay in the output folder, so importing again resumes).
"""
from __future__ import annotations

import json
import os
import traceback
from dataclasses import dataclass

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatProperty, IntProperty, PointerProperty, StringProperty

from . import bridge, deps, jobs, scene as scene_builder
from .operators import JobOperator, announce, error_text, start_job
from .panels import SubPanel, idle_column

IMPORT_LABEL = "Importing city block"
MERGE_ABOVE = 300  # buildings: above this, one merged object keeps the viewport fast
GEOREFERENCE_KEYS = ("SRID", "crs x", "crs y")  # BlenderGIS's scene properties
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


def scene_origin(scene, manifest: dict) -> tuple:
    """The scene's georeferenced origin for this block (its own, if it has one in the block's CRS)."""
    srid = scene.get("SRID")
    if srid is not None and manifest["crs"] is not None and str(srid) != manifest["crs"]:
        raise ValueError(f"the scene is georeferenced in {srid} but the block is in {manifest['crs']}: "
                         f"import it into another scene")
    if srid is not None and "crs x" in scene and "crs y" in scene:
        return float(scene["crs x"]), float(scene["crs y"])
    return tuple(float(v) for v in manifest["origin"])


def build_block(scene, manifest: dict, clouds: dict, directory: str, merge: str = "AUTO") -> dict:
    """One collection: orthophoto plane, buildings (separate or merged), the height material; georeference keys.
    Everything or nothing: on failure what was made is removed and the scene's keys are untouched."""
    builder = scene_builder.Builder()
    name = scene_builder.unique_name(f"Block {os.path.splitext(os.path.basename(manifest['image']))[0]}")
    origin = scene_origin(scene, manifest)
    shift = np.array(manifest["origin"], dtype=np.float64) - origin  # block frame -> scene frame
    done = [entry for entry in manifest["buildings"] if entry["status"] == "done"]
    merged = merge == "MERGED" or (merge == "AUTO" and len(done) > MERGE_ABOVE)
    try:
        collection = builder.keep(bpy.data.collections.new(name))
        photo_path = os.path.join(directory, manifest["orthophoto"]["file"])
        image = scene_builder.load_image(builder, photo_path)
        left, bottom, right, top = manifest["orthophoto"]["bounds"]
        plane_material = scene_builder.photo_material(builder, f"{name} orthophoto", image)
        plane = builder.keep(bpy.data.objects.new(f"{name} orthophoto", scene_builder.ground_plane(
            builder, f"{name} orthophoto", right - left, top - bottom, plane_material)))
        plane.location = (left - origin[0], top - origin[1], 0.0)
        collection.objects.link(plane)

        all_points = [clouds[entry["id"]] for entry in done]
        stacked = np.concatenate(all_points) if all_points else np.zeros((0, 3))
        high = max([entry["top_height"] for entry in done], default=1.0)
        height_mat = scene_builder.height_material(builder, f"{name} height", 0.0, high)
        radius = scene_builder.point_radius(all_points[0]) if all_points else 0.1
        group = scene_builder.points_node_group(builder, f"{name} points", radius)
        objects = []

        def add_cloud(label: str, points: np.ndarray, location) -> object:
            mesh = scene_builder.cloud_mesh(builder, label, points - np.asarray(location))
            obj = builder.keep(bpy.data.objects.new(label, mesh))
            obj.location = tuple(float(v) for v in location)
            modifier = obj.modifiers.new("AIM2PC Points", "NODES")
            modifier.node_group = group
            scene_builder.set_modifier_input(modifier, group, "Radius", radius)
            scene_builder.set_modifier_input(modifier, group, "Material", height_mat)
            obj.data.materials.append(height_mat)
            collection.objects.link(obj)
            objects.append(obj)
            return obj

        if merged and done:
            obj = add_cloud(f"{name} buildings", stacked + [*shift, 0.0], (0.0, 0.0, 0.0))
            index = np.concatenate([np.full(len(p), i, np.int32) for i, p in enumerate(all_points)])
            attribute = obj.data.attributes.new("building", "INT", "POINT")
            attribute.data.foreach_set("value", index)
            obj["aim2pc_building_ids"] = json.dumps([entry["id"] for entry in done])
        else:
            for entry, points in zip(done, all_points):
                location = (entry["centroid"][0] - origin[0], entry["centroid"][1] - origin[1], 0.0)
                obj = add_cloud(entry["id"], points + [*shift, 0.0], location)
                obj["aim2pc_eave_height"] = float(entry["eave_height"])
                obj["aim2pc_top_height"] = float(entry["top_height"])
                obj["aim2pc_centroid"] = [float(v) for v in entry["centroid"]]
        collection["aim2pc_manifest"] = os.path.join(directory, "manifest.json")
        scene.collection.children.link(collection)
    except BaseException:
        builder.discard()
        raise
    # Nothing below can fail: the scene is now georeferenced as BlenderGIS reads it.
    if manifest["crs"] is not None:
        scene["SRID"] = manifest["crs"]
    scene["crs x"], scene["crs y"] = origin
    return {"collection": collection, "plane": plane, "buildings": objects}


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
        built = build_block(target, manifest, clouds, request.directory, request.merge)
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


class AIM2PCBlockSettings(bpy.types.PropertyGroup):
    """The panel's block inputs (``scene.aim2pc_block``); the button passes them to the operator."""

    image: StringProperty(name="Orthophoto", subtype="FILE_PATH",
                          description="A GeoTIFF, or a PNG/JPEG with its world file")
    footprints: StringProperty(name="Footprints", subtype="FILE_PATH", description="Building footprints (GeoJSON)")
    directory: StringProperty(name="Output Folder", subtype="DIR_PATH", default="//aim2pc_block/")
    id_field: StringProperty(name="Id Field")
    eave_height: FloatProperty(name="Eave Height", default=0.0, min=0.0, unit="LENGTH",
                               description="0: from the footprints' attributes or the default")
    points: IntProperty(name="Points", default=10000, min=16, max=200000)
    merge: EnumProperty(name="Objects", items=MERGE_MODES, default="AUTO")


class AIM2PC_PT_city_block(SubPanel, bpy.types.Panel):
    bl_idname = "AIM2PC_PT_city_block"
    bl_label = "City Block"

    def draw(self, context):
        settings = context.scene.aim2pc_block
        column = idle_column(self.layout)
        for name in ("image", "footprints", "directory", "id_field", "eave_height", "points", "merge"):
            column.prop(settings, name)
        if "SRID" in context.scene:
            column.label(text=f"Scene: {context.scene['SRID']}, origin {context.scene.get('crs x', 0):.0f} "
                              f"{context.scene.get('crs y', 0):.0f}", icon="WORLD")
        operator = column.operator("aim2pc.import_block", icon="OUTLINER_COLLECTION")
        for name in ("image", "footprints", "directory", "id_field", "eave_height", "points", "merge"):
            setattr(operator, name, getattr(settings, name))


CLASSES = (AIM2PCBlockSettings, AIM2PC_OT_import_block, AIM2PC_PT_city_block)


def register() -> None:
    bpy.types.Scene.aim2pc_block = PointerProperty(type=AIM2PCBlockSettings)


def unregister() -> None:
    if hasattr(bpy.types.Scene, "aim2pc_block"):
        del bpy.types.Scene.aim2pc_block
