"""The RoofGraphDataset layout of a building mesh: its crop, roof label and OBJ.

``aim2pc_addon.datagen.layout`` writes every file of a building with these:

- ``dt_roof_label/NAME.verts`` and ``NAME.faces``: the upward-facing polygons
  (the roof) in image pixels, x right and y down, pixel edges at integers;
- ``res_obj/NAME.obj``: the building mesh in the dataset's frame (Y up, an OBJ
  vertex (X, Y, Z) over pixel (X, -Z) at height Y, in pixels),

so that ``python -m engine prepare --source <folder>`` reads them exactly as
it reads the RoofGraphDataset. Each file is written to a temporary name in
its folder and then renamed.
"""
from __future__ import annotations

import math
import os
import re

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

    @classmethod
    def from_crop(cls, left: float, top: float, width: int, height: int, gsd: float, ground: float = 0.0,
                  roof_top: float = 0.0) -> "Frame":
        """A frame given by its crop (world metres of the top-left corner, size in pixels)."""
        frame = cls.__new__(cls)
        frame.left, frame.top, frame.width, frame.height, frame.gsd = left, top, int(width), int(height), gsd
        frame.ground, frame.roof_top = ground, roof_top
        return frame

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


def write_text(path: str, lines) -> None:
    """Write ``lines`` to a temporary file beside ``path``, then rename it into place."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    temporary = os.path.join(folder, f".{os.path.basename(path)}.{os.getpid()}.part")
    try:
        with open(temporary, "w") as handle:
            handle.writelines(lines)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def write_label(folder: str, name: str, pixels: np.ndarray, roofs: list[list[int]]) -> None:
    used = sorted({v for polygon in roofs for v in polygon})
    index = {v: i for i, v in enumerate(used)}
    write_text(os.path.join(folder, "dt_roof_label", f"{name}.verts"),
               (f"{pixels[v, 0]:.4f},{pixels[v, 1]:.4f}\n" for v in used))
    write_text(os.path.join(folder, "dt_roof_label", f"{name}.faces"),
               (" ".join(str(index[v]) for v in polygon) + "\n" for polygon in roofs))


def write_obj(path: str, pixels: np.ndarray, polygons) -> None:
    header = ["# AIM2PC export: Y up, vertex (X, Y, Z) over image pixel (X, -Z) at height Y\n"]
    vertices = (f"v {c:.5f} {h:.5f} {-r:.5f}\n" for c, r, h in pixels)
    faces = ("f " + " ".join(str(v + 1) for v in polygon) + "\n" for polygon in polygons if len(polygon) >= 3)
    write_text(path, [*header, *vertices, *faces])
