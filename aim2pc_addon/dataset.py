"""Export modelled buildings as training data in the RoofGraphDataset layout.

For each selected mesh object this writes, under the output folder,

- ``dt_roof_image/NAME.jpg``: a straight-down orthographic Cycles render of the
  scene over the building's footprint (plus a margin), at ``gsd`` metres per
  pixel: the "aerial photo";
- ``dt_roof_label/NAME.verts`` and ``NAME.faces``: the upward-facing polygons
  (the roof) in image pixels, x right and y down, pixel edges at integers;
- ``res_obj/NAME.obj``: the building mesh in the dataset's frame (Y up, an OBJ
  vertex (X, Y, Z) over pixel (X, -Z) at height Y, in pixels),

so that ``python -m engine prepare --source <folder>`` turns them into
training samples exactly as it does the RoofGraphDataset. Rendering changes
the scene's camera and render settings only for the moment it runs; they
are restored, and the temporary camera removed, whatever happens.
"""
from __future__ import annotations

import math
import os
import re

import bpy
import numpy as np

LAYOUT = ("dt_roof_image", "dt_roof_label", "res_obj")
ROOF_NORMAL_Z = 0.2  # a polygon whose normal points up by more than this is roof


def safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "building"


def world_mesh(obj, depsgraph):
    """Vertices (V, 3) in world space and polygons (lists of ids) of the object with its modifiers."""
    evaluated = obj.evaluated_get(depsgraph)
    mesh = evaluated.to_mesh()
    try:
        matrix = np.array(obj.matrix_world)
        co = np.empty(len(mesh.vertices) * 3, dtype=np.float64)
        mesh.vertices.foreach_get("co", co)
        co = co.reshape(-1, 3)
        world = co @ matrix[:3, :3].T + matrix[:3, 3]
        polygons = [list(p.vertices) for p in mesh.polygons]
    finally:
        evaluated.to_mesh_clear()
    return world, polygons


class Frame:
    """World metres <-> image pixels for one crop: col = (x - left) / gsd, row = (top - y) / gsd."""

    def __init__(self, vertices: np.ndarray, gsd: float, margin: int):
        low, high = vertices.min(axis=0), vertices.max(axis=0)
        self.gsd = gsd
        self.left = low[0] - margin * gsd
        self.top = high[1] + margin * gsd
        self.ground = low[2]
        self.width = int(math.ceil((high[0] - low[0]) / gsd)) + 2 * margin
        self.height = int(math.ceil((high[1] - low[1]) / gsd)) + 2 * margin
        self.roof_top = high[2]

    def pixels(self, world: np.ndarray) -> np.ndarray:
        """(col, row, height) in pixels."""
        return np.column_stack([(world[:, 0] - self.left) / self.gsd, (self.top - world[:, 1]) / self.gsd,
                                (world[:, 2] - self.ground) / self.gsd])


def roof_polygons(world: np.ndarray, polygons, frame: Frame) -> list[list[int]]:
    roofs = []
    for polygon in polygons:
        if len(polygon) < 3:
            continue
        points = world[polygon]
        normal = np.zeros(3)
        for a, b in zip(points, np.roll(points, -1, axis=0)):  # Newell's method
            normal += np.array([(a[1] - b[1]) * (a[2] + b[2]), (a[2] - b[2]) * (a[0] + b[0]),
                                (a[0] - b[0]) * (a[1] + b[1])])
        length = np.linalg.norm(normal)
        if length > 0 and normal[2] / length > ROOF_NORMAL_Z and points[:, 2].mean() > frame.ground + 1e-6:
            roofs.append(polygon)
    return roofs


def write_label(folder: str, name: str, pixels: np.ndarray, roofs: list[list[int]]) -> None:
    used = sorted({v for polygon in roofs for v in polygon})
    index = {v: i for i, v in enumerate(used)}
    with open(os.path.join(folder, "dt_roof_label", f"{name}.verts"), "w") as handle:
        handle.writelines(f"{pixels[v, 0]:.4f},{pixels[v, 1]:.4f}\n" for v in used)
    with open(os.path.join(folder, "dt_roof_label", f"{name}.faces"), "w") as handle:
        handle.writelines(" ".join(str(index[v]) for v in polygon) + "\n" for polygon in roofs)


def write_obj(path: str, pixels: np.ndarray, polygons) -> None:
    with open(path, "w") as handle:
        handle.write("# AIM2PC export: Y up, vertex (X, Y, Z) over image pixel (X, -Z) at height Y\n")
        handle.writelines(f"v {c:.5f} {h:.5f} {-r:.5f}\n" for c, r, h in pixels)
        handle.writelines("f " + " ".join(str(v + 1) for v in polygon) + "\n"
                          for polygon in polygons if len(polygon) >= 3)


def render_top_view(scene, frame: Frame, path: str, samples: int) -> None:
    """Render straight down over the crop to a JPEG; the scene's settings are restored afterwards."""
    render = scene.render
    saved = {
        "camera": scene.camera, "engine": render.engine, "x": render.resolution_x, "y": render.resolution_y,
        "percentage": render.resolution_percentage, "aspect": (render.pixel_aspect_x, render.pixel_aspect_y),
        "format": render.image_settings.file_format, "mode": render.image_settings.color_mode,
        "quality": render.image_settings.quality, "filepath": render.filepath,
        "samples": scene.cycles.samples if hasattr(scene, "cycles") else None,
    }
    camera_data = bpy.data.cameras.new("AIM2PC export camera")
    camera = bpy.data.objects.new("AIM2PC export camera", camera_data)
    try:
        camera_data.type = "ORTHO"
        camera_data.ortho_scale = max(frame.width, frame.height) * frame.gsd
        lift = max(frame.width, frame.height) * frame.gsd
        camera_data.clip_end = (frame.roof_top - frame.ground) + 4.0 * lift
        camera.location = (frame.left + frame.width * frame.gsd / 2.0, frame.top - frame.height * frame.gsd / 2.0,
                           frame.roof_top + lift)
        scene.collection.objects.link(camera)
        scene.camera = camera
        render.engine = "CYCLES"
        if saved["samples"] is not None:
            scene.cycles.samples = samples
        render.resolution_x, render.resolution_y = frame.width, frame.height
        render.resolution_percentage = 100
        render.pixel_aspect_x = render.pixel_aspect_y = 1.0
        render.image_settings.file_format = "JPEG"
        render.image_settings.color_mode = "RGB"
        render.image_settings.quality = 95
        render.filepath = path
        bpy.ops.render.render(write_still=True)
    finally:
        scene.camera = saved["camera"]
        render.engine = saved["engine"]
        render.resolution_x, render.resolution_y = saved["x"], saved["y"]
        render.resolution_percentage = saved["percentage"]
        render.pixel_aspect_x, render.pixel_aspect_y = saved["aspect"]
        render.image_settings.file_format = saved["format"]
        render.image_settings.color_mode = saved["mode"]
        render.image_settings.quality = saved["quality"]
        render.filepath = saved["filepath"]
        if saved["samples"] is not None:
            scene.cycles.samples = saved["samples"]
        bpy.data.objects.remove(camera)
        bpy.data.cameras.remove(camera_data)


def export_building(scene, obj, folder: str, gsd: float, margin: int = 16, samples: int = 16) -> dict:
    """Write one building in the RoofGraphDataset layout; returns its name and image size."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    world, polygons = world_mesh(obj, depsgraph)
    if len(world) < 4 or not polygons:
        raise ValueError(f"{obj.name} has no faces to export")
    frame = Frame(world, gsd, margin)
    roofs = roof_polygons(world, polygons, frame)
    if not roofs:
        raise ValueError(f"{obj.name} has no upward-facing faces (no roof) to label")
    name = safe_name(obj.name)
    for part in LAYOUT:
        os.makedirs(os.path.join(folder, part), exist_ok=True)
    pixels = frame.pixels(world)
    write_label(folder, name, pixels, roofs)
    write_obj(os.path.join(folder, "res_obj", f"{name}.obj"), pixels, polygons)
    render_top_view(scene, frame, os.path.join(folder, "dt_roof_image", f"{name}.jpg"), samples)
    return {"name": name, "width": frame.width, "height": frame.height, "roof_faces": len(roofs)}
