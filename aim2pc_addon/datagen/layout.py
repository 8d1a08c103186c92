"""Every file of one building, written by one path for generated and for modelled buildings alike.

``write_building`` takes a mesh object and its crop and writes, under the
output folder: the RoofGraphDataset layout (``dt_roof_image/NAME.jpg`` rendered
with Cycles, ``dt_roof_label/NAME.verts/.faces``, ``res_obj/NAME.obj``), the
rendered mask ``masks/NAME.png``, the Blender-sampled points ``points/NAME.npy``
(float32 (N, 3), building frame in source pixels: x = column, y = -row,
z = height) and, last, ``meta/NAME.json``: a building whose meta file exists is
finished (resume skips it). Off nadir, the label, OBJ and points are the
building as the tilted view shows it (``render.as_seen``): each point at the
pixel it is seen at, with its true height, so the walls facing the camera lean
with the view. Orthorectified (``rectify``), the view, mask, label, mesh and
points are resampled onto the ground plane as an orthophoto is (``render.as_seen``),
``footprints/NAME.png`` holds the building's outline seen straight down (what a
cadastre or a footprint layer gives) and the meta records ``lean_per_m``.
"""
from __future__ import annotations

import os

import bpy
import numpy as np

from . import dataset, render, sampling

PARTS = ("dt_roof_image", "dt_roof_label", "res_obj", "masks", "footprints", "points", "meta")


def is_finished(folder: str, name: str) -> bool:
    return os.path.isfile(os.path.join(folder, "meta", f"{name}.json"))


def save_points(path: str, points: np.ndarray) -> None:
    folder = os.path.dirname(path)
    os.makedirs(folder, exist_ok=True)
    temporary = os.path.join(folder, f".{os.path.basename(path)}.{os.getpid()}.part")
    try:
        with open(temporary, "wb") as handle:
            np.save(handle, points.astype(np.float32), allow_pickle=False)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def write_building(scene, obj, frame, folder: str, name: str, meta: dict, points: int = 10000, samples: int = 16,
                   seed: int = 0, threads: int = 0, tilt_deg: float = 0.0, tilt_azimuth_deg: float = 0.0,
                   rectify: bool = False) -> dict:
    """Write the building ``obj`` over ``frame`` (a dataset.Frame) as ``name``; returns its meta record."""
    from ..common.bridge import engine

    depsgraph = bpy.context.evaluated_depsgraph_get()
    world, polygons = dataset.world_mesh(obj, depsgraph)
    if len(world) < 4 or not polygons:
        raise ValueError(f"{obj.name} has no faces to export")
    roofs = dataset.roof_polygons(world, polygons, frame)
    if not roofs:
        raise ValueError(f"{obj.name} has no upward-facing faces (no roof) to label")
    # Off nadir, the label, mesh and points are the building as the view shows it (render.as_seen): the
    # camera's pixels with true heights, so that they agree with the rendered view and mask; the label keeps
    # the roof faces the view sees from above.
    rectify = bool(rectify and tilt_deg)
    seen = render.as_seen(world, frame, tilt_deg, tilt_azimuth_deg, rectify)
    if tilt_deg:
        roofs = render.facing_camera(world, seen, roofs)
    pixels = frame.pixels(seen)
    dataset.write_label(folder, name, pixels, roofs)
    dataset.write_obj(os.path.join(folder, "res_obj", f"{name}.obj"), pixels, polygons)
    render.render_view(scene, frame, os.path.join(folder, "dt_roof_image", f"{name}.jpg"), samples, seed % 2 ** 31,
                       threads, tilt_deg, tilt_azimuth_deg)
    render.render_mask(scene, obj, frame, os.path.join(folder, "masks", f"{name}.png"), threads, tilt_deg,
                       tilt_azimuth_deg)
    extra = {}
    if rectify:
        render.rectify_image(os.path.join(folder, "dt_roof_image", f"{name}.jpg"), frame, tilt_deg, tilt_azimuth_deg)
        render.rectify_image(os.path.join(folder, "masks", f"{name}.png"), frame, tilt_deg, tilt_azimuth_deg,
                             nearest=True)
        render.render_mask(scene, obj, frame, os.path.join(folder, "footprints", f"{name}.png"), threads)
        extra = {"orthorectified": True, "lean_per_m": render.ground_lean(tilt_deg, tilt_azimuth_deg).tolist()}
    cloud = frame.pixels(render.as_seen(sampling.sample_surface(obj, points, seed), frame, tilt_deg, tilt_azimuth_deg,
                                        rectify))
    save_points(os.path.join(folder, "points", f"{name}.npy"),
                np.column_stack([cloud[:, 0], -cloud[:, 1], cloud[:, 2]]))
    record = {**meta, **extra, "name": name, "width": frame.width, "height": frame.height, "roof_faces": len(roofs)}
    engine("data.synthetic").write_json(os.path.join(folder, "meta", f"{name}.json"), record)
    return record


def export_object(scene, obj, folder: str, gsd: float, margin: int = 16, samples: int = 16,
                  points: int = 10000) -> dict:
    """A modelled building (a mesh object with its modifiers) over its own footprint plus ``margin`` pixels."""
    world, _ = dataset.world_mesh(obj, bpy.context.evaluated_depsgraph_get())
    if len(world) < 4:
        raise ValueError(f"{obj.name} has no faces to export")
    frame = dataset.Frame(world, gsd, margin)
    name = dataset.safe_name(obj.name)
    meta = {"source": "modelled", "object": obj.name, "gsd_m": gsd, "margin_px": margin, "points": points,
            "samples": samples}
    from ..common.bridge import engine

    return write_building(scene, obj, frame, folder, name, meta, points=points, samples=samples,
                          seed=engine("data.prepare").seed_of(name))
