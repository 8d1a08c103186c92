"""Reconstruct: the single-image operator, what it reads from the panel and what its job does."""
from __future__ import annotations

import os
import traceback
from dataclasses import dataclass, field

import bpy
import numpy as np

from ..common import bridge, deps, jobs
from ..common.errors import error_text
from ..common.georef import image_georeference
from ..common.operators import JobOperator, start_job
from ..common.sun import given_sun_values, sun_when
from ..common.surface import absolute, surface_settings
from . import scene as scene_builder
from .properties import chosen_checkpoint, chosen_steps
from .steps import checkpoint_steps, steps_problem

RECONSTRUCT_LABEL = "Reconstructing"


@dataclass(frozen=True)
class Request:
    """What the worker needs, read from the panel on the main thread (the worker never touches bpy)."""

    scene_name: str
    image: str
    mask: "str | np.ndarray | None"  # a file, pixels (H, W) bool from a Blender image, or None: automatic
    outline: "tuple | None"  # (vertices (V, 2) in image pixels, faces) of a drawn outline object
    checkpoint: str | None
    points: int
    steps: int | None
    seed: int
    device: str
    gsd: float | None
    make_mesh: bool
    eave_height: float | None = None
    ridge_height: float | None = None
    storeys: float | None = None
    sun_azimuth: float | None = None  # degrees clockwise from north; None: solved from the shadow
    sun_elevation: float | None = None  # degrees; None: not known (the default heights)
    mesh_method: str = "SOLID"
    setup_camera: bool = False
    georeference: "tuple | None" = None  # (crs, top-left corner) of a GeoTIFF or world-file image
    surface: dict = field(default_factory=dict)  # the engine's ndsm, dsm + dtm or lidar (common.surface)
    at_altitude: bool = False  # the building at its ground's altitude (else on a flat ground)
    sun_when: dict = field(default_factory=dict)  # the engine's sun_date or sun_time (common.sun.sun_when)
    height_correction: str = "none"  # the engine's: the shadow's heights as read, or "learned"

    @classmethod
    def from_scene(cls, scene) -> "tuple[Request | None, str]":
        settings = scene.aim2pc
        image = bpy.path.abspath(settings.image.strip()) if settings.image.strip() else ""
        mask = bpy.path.abspath(settings.mask.strip()) if settings.mask.strip() else None
        checkpoint = chosen_checkpoint(settings)
        if not image:
            return None, "Choose an aerial image first"
        if not os.path.isfile(image):
            return None, f"Aerial image not found: {image}"
        if mask is not None and not os.path.isfile(mask):
            return None, f"Building mask not found: {mask}"
        if checkpoint is not None and not os.path.isfile(checkpoint):
            return None, f"Checkpoint not found: {checkpoint}"
        steps = chosen_steps(settings)
        problem = steps_problem(steps, checkpoint_steps(checkpoint)) if not deps.missing() else ""
        if problem:
            return None, problem
        located = image_georeference(image)
        gsd = (located.gsd if located is not None else float(settings.gsd)) if settings.use_gsd else None
        surface, when = {}, {}
        if settings.use_gsd:
            surface, problem = surface_settings(settings.surface_kind, absolute(settings.surface_model),
                                                absolute(settings.terrain))
            when, problem = (None, problem) if surface is None else sun_when(settings.sun_date, settings.sun_time,
                                                                             settings.sun_elevation)
            if when is None:
                return None, problem
            if (surface or when) and (located is None or located.crs is None):
                needs = "A Surface Model" if surface else "Sun Date and Sun Time"
                return None, (f"{needs} needs the aerial image's place: give a GeoTIFF, or a photo with its world "
                              f"file and .prj beside it")
        outline = None
        if settings.mask_object is not None:
            outline, problem = outline_polygons(settings.mask_object, gsd=gsd or 1.0)
            if outline is None:
                return None, problem
            mask = None
        elif settings.mask_image is not None:
            mask = image_mask(settings.mask_image)
        return cls(scene_name=scene.name, image=os.path.normpath(image),
                   mask=os.path.normpath(mask) if isinstance(mask, str) else mask, outline=outline,
                   checkpoint=os.path.normpath(checkpoint) if checkpoint else None,
                   points=int(settings.points), steps=steps, seed=int(settings.seed),
                   device=settings.device, gsd=gsd, make_mesh=bool(settings.make_mesh),
                   mesh_method=settings.mesh_method, setup_camera=bool(settings.setup_camera),
                   georeference=(located.crs, located.corner) if gsd and located and located.crs else None,
                   surface=surface, at_altitude=bool(settings.at_altitude), sun_when=when,
                   **metric_heights(settings)), ""


def metric_heights(settings) -> dict:
    """The panel's heights in metres, the sun and the Height Correction; 0 (or no True Size) leaves each to the
    engine's rule."""
    if not settings.use_gsd:
        return {}
    heights = {name: float(getattr(settings, name)) or None for name in ("eave_height", "ridge_height", "storeys")}
    elevation, azimuth = given_sun_values(settings.sun_elevation, settings.sun_azimuth)
    return {**heights, "sun_elevation": elevation, "sun_azimuth": azimuth,
            "height_correction": settings.height_correction}


def image_mask(image) -> np.ndarray:
    """A Blender image as a boolean mask (H, W), rows from the top like the engine's images (main thread)."""
    width, height = image.size
    pixels = np.empty(width * height * 4, dtype=np.float32)
    image.pixels.foreach_get(pixels)
    rgba = pixels.reshape(height, width, 4)[::-1]  # Blender's rows start at the bottom
    return rgba[..., :3].mean(axis=2) > 0.5


def outline_polygons(obj, gsd: float = 1.0):
    """The outline of a mesh or curve object over the photo plane, in image pixels: ((V, 2), faces) (main thread).

    The photo plane lies in the building frame (x = column, y = -row, in pixels or metres), so a world
    point (x, y) is pixel (x / gsd, -y / gsd). Faces give the footprint; a face-less outline (an
    unfilled curve, an edge loop) is taken in its vertex order as one polygon.
    """
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        world = np.array([tuple(obj.matrix_world @ v.co) for v in mesh.vertices], dtype=np.float64).reshape(-1, 3)
        faces = [list(polygon.vertices) for polygon in mesh.polygons]
    finally:
        evaluated.to_mesh_clear()
    if len(world) < 3:
        return None, f"Outline object '{obj.name}' has fewer than 3 points: draw the footprint over the photo"
    pixels = np.column_stack([world[:, 0] / gsd, -world[:, 1] / gsd])
    return (pixels, faces or [list(range(len(pixels)))]), ""


def given_sun(request: Request, photo) -> dict:
    """The panel's sun as the engine takes it (``engine.heights.sun.given_sun``, as ``reconstruct`` calls it: a
    date or time at the georeferenced image's centre)."""
    from types import SimpleNamespace

    settings = SimpleNamespace(sun_azimuth=request.sun_azimuth, sun_elevation=request.sun_elevation,
                               sun_time=request.sun_when.get("sun_time"), sun_date=request.sun_when.get("sun_date"),
                               latitude=None, longitude=None)
    return bridge.engine("cli.reconstruct").given_sun_of(settings, photo)


def run_engine(request: Request, job: jobs.Job):
    """The worker thread's part: import the engine (torch), reconstruct and, when asked, build the LoD2
    solid; no bpy here. Returns (reconstruction, solid or None)."""
    job.detail("Loading the engine")
    pipeline = deps.load_engine()
    cancelled = bridge.engine("errors").Cancelled
    mask = request.mask
    if request.outline is not None:
        mask = bridge.engine("core.masks").outline_mask(request.image, *request.outline)
    photo = surface = None
    if request.surface or request.sun_when:  # the image's georeference places them (checked in from_scene)
        photo = bridge.engine("cli.reconstruct").georeference(request.image, force_gsd=True)
        surface_module = bridge.engine("heights.surface")
        files = surface_module.surface_files(**request.surface)
        surface = surface_module.open_surface_model(files, photo.crs, photo.bounds) if files else None
    try:
        result = pipeline.reconstruct(request.image, mask=mask, checkpoint=request.checkpoint,
                                      points=request.points, steps=request.steps, seed=request.seed,
                                      device=request.device, gsd=request.gsd, progress=job.progress,
                                      cancel=job.cancel_event, eave_height=request.eave_height,
                                      ridge_height=request.ridge_height, storeys=request.storeys,
                                      sun=given_sun(request, photo), height_correction=request.height_correction,
                                      surface=surface, photo=photo)
    except cancelled:
        raise jobs.Cancelled() from None
    finally:
        if surface is not None:
            surface.close()
    solid = None
    if request.make_mesh and request.mesh_method == "SOLID":
        job.detail("Building the LoD2 solid")
        solid = bridge.engine("lod2.solid").solid_from_reconstruction(result)
    return result, solid


def finish(request: Request, job: jobs.Job, kind: str, payload, report) -> bool:
    """Build the result, or say why not, on the main thread; True when something was added."""
    name = os.path.basename(request.image)
    if kind == "cancelled":
        where = f" at step {job.step} of {job.total}" if job.total else ""
        text = f"Reconstruction of {name} cancelled{where}; the scene is unchanged"
        jobs.set_status("WARNING", text)
        report({"WARNING"}, text)
        return False
    if kind == "error":
        text = f"Reconstruction of {name} failed: {error_text(payload)}. The scene is unchanged"
        jobs.set_status("ERROR", text)
        report({"ERROR"}, text)
        return False
    target = bpy.data.scenes.get(request.scene_name)
    if target is None:
        text = f"Scene '{request.scene_name}' is gone; the reconstruction of {name} was dropped"
        jobs.set_status("ERROR", text)
        report({"ERROR"}, text)
        return False
    payload, solid = payload
    try:
        objects = scene_builder.build(target, payload, request.image, make_mesh=request.make_mesh, solid=solid,
                                      set_scene_camera=request.setup_camera, georeference=request.georeference,
                                      at_altitude=request.at_altitude)
    except Exception as error:  # noqa: BLE001 - the builder already removed what it made
        traceback.print_exc()
        text = f"Building the scene for {name} failed: {error_text(error)}. The scene is unchanged"
        jobs.set_status("ERROR", text)
        report({"ERROR"}, text)
        return False
    collection = objects["collection"]
    size = f"at {request.gsd:g} m/px" if request.gsd else "in pixels (True Size off)"
    placed = f", georeferenced in {target.get('SRID')}" if request.georeference else ""
    text = (f"Reconstructed {len(payload.points)} points of {name} {size} into collection '{collection.name}'"
            f"{placed} in {job.elapsed:.0f} s")
    level = "INFO"
    if solid is not None and solid.warnings:
        level, text = "WARNING", f"{text}; the solid: {'; '.join(solid.warnings)}"
    jobs.set_status(level, text)
    report({level}, text)
    return True


class AIM2PC_OT_reconstruct(JobOperator, bpy.types.Operator):
    """Reconstruct the building's point cloud from the aerial image and mask (on a background thread)"""

    bl_idname = "aim2pc.reconstruct"
    bl_label = "Reconstruct"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        return start_job(self, RECONSTRUCT_LABEL, lambda: Request.from_scene(context.scene), run_engine, finish,
                         lambda request: f"Reconstructing {os.path.basename(request.image)} in the background")
