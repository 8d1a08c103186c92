"""The true roof height field of a building mesh, per pixel of its letterboxed image.

The meshes of the RoofGraphDataset were made by extruding roofs drawn on the
image straight down (CONVENTIONS.md), so a top-down z-buffer that keeps the
highest face over each pixel centre is the height a photo shows. Each
non-vertical polygon is filled with OpenCV (any simple polygon, convex or
not) and evaluated on its own plane, which is exact for the planar faces of
these meshes. The downhill direction of the winning face is kept too: it is
what the roof network learns to read from the shading.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import EngineError
from ..core.frame import EAVE_HEIGHT, RIDGE_HEIGHT

# A face whose normal's vertical part is below this is a wall: it has no area seen from above.
VERTICAL_NORMAL_Z = 1e-3
# Slopes below this (height per pixel) count as flat: no downhill direction.
FLAT_SLOPE = 1e-3
# A rise from eave to top below this (source pixels) is no rise: the float16 height raster cannot resolve it.
MIN_RISE = 0.05


def read_obj_polygons(path: Path) -> list[np.ndarray]:
    """The polygons of an OBJ file as arrays (K, 3) of building-frame points (x = X, y = Z, z = Y)."""
    path = Path(path)
    if not path.is_file():
        raise EngineError(f"mesh missing: {path.name}")
    vertices, polygons = [], []
    try:
        for line in path.read_text().splitlines():
            if line.startswith("v "):
                vertices.append([float(v) for v in line.split()[1:4]])
            elif line.startswith("f "):
                polygons.append([int(token.split("/")[0]) for token in line.split()[1:]])
    except (ValueError, UnicodeDecodeError) as error:
        raise EngineError(f"unreadable mesh {path.name}: {error}") from None
    table = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    out = []
    for face in polygons:
        ids = [v - 1 if v > 0 else len(table) + v for v in face]
        if len(ids) >= 3 and all(0 <= i < len(table) for i in ids):
            xyz = table[ids]
            out.append(np.stack([xyz[:, 0], xyz[:, 2], xyz[:, 1]], axis=1))
    if not out:
        raise EngineError(f"mesh {path.name} has no faces")
    return out


def newell_normal(polygon: np.ndarray) -> np.ndarray:
    following = np.roll(polygon, -1, axis=0)
    normal = np.array([
        np.sum((polygon[:, 1] - following[:, 1]) * (polygon[:, 2] + following[:, 2])),
        np.sum((polygon[:, 2] - following[:, 2]) * (polygon[:, 0] + following[:, 0])),
        np.sum((polygon[:, 0] - following[:, 0]) * (polygon[:, 1] + following[:, 1])),
    ])
    length = np.linalg.norm(normal)
    return normal / length if length > 0 else normal


def rasterise_roof(polygons: list[np.ndarray], letterbox) -> tuple[np.ndarray, np.ndarray]:
    """Height (S, S) in source units (0 where nothing is) and downhill direction (S, S, 2) as (d col, d row).

    ``polygons`` are in the building frame of the source image (x = column,
    y = -row, z = height); ``letterbox`` places that image in the S-pixel square.
    """
    size = letterbox.size
    height = np.zeros((size, size), dtype=np.float64)
    downhill = np.zeros((size, size, 2), dtype=np.float64)
    centres = np.arange(size) + 0.5
    for polygon in polygons:
        normal = newell_normal(polygon)
        if abs(normal[2]) < VERTICAL_NORMAL_Z:
            continue
        u, v = letterbox.to_square(polygon[:, 0], -polygon[:, 1])
        coverage = np.zeros((size, size), dtype=np.uint8)
        # Half-pixel shift: pixel (c, r) is covered when its centre (c + 0.5, r + 0.5) is (engine.core.masks.polygon_mask).
        points = np.round((np.stack([u, v], axis=1) - 0.5) * 16).astype(np.int32)
        cv2.fillPoly(coverage, [points], 1, lineType=cv2.LINE_8, shift=4)
        rows, cols = np.nonzero(coverage)
        if not len(rows):
            continue
        x, minus_row = letterbox.to_source(centres[cols], centres[rows])
        y = -np.asarray(minus_row)
        origin = polygon.mean(axis=0)
        z = origin[2] - (normal[0] * (x - origin[0]) + normal[1] * (y - origin[1])) / normal[2]
        # Edge pixels whose centre lies just outside the face would extrapolate its plane.
        z = np.clip(z, polygon[:, 2].min(), polygon[:, 2].max())
        higher = z > height[rows, cols]
        rows, cols, z = rows[higher], cols[higher], z[higher]
        height[rows, cols] = z
        # Height rises along (-nx, -ny) / nz in (x, y); downhill in (col, row) is (nx, -ny) / nz.
        slope = np.array([normal[0], -normal[1]]) / normal[2]
        magnitude = np.linalg.norm(slope)
        downhill[rows, cols] = slope / magnitude if magnitude * letterbox.scale > FLAT_SLOPE else 0.0
    return height.astype(np.float32), downhill.astype(np.float32)


def mesh_roof_field(obj_path, letterbox) -> tuple[np.ndarray, np.ndarray]:
    """:func:`rasterise_roof` of an OBJ file in the RoofGraphDataset's Y-up pixel frame."""
    return rasterise_roof(read_obj_polygons(obj_path), letterbox)


def building_levels(item: dict) -> tuple[float, float]:
    """Eave and top of a prepared building in source pixels: its own (a generated building's
    ``roof_levels``) or the RoofGraphDataset's construction constants."""
    if "roof_levels" in item:
        eave, top = (float(v) for v in item["roof_levels"])
        return eave, top
    return EAVE_HEIGHT, RIDGE_HEIGHT


def relative_roof(item: dict) -> np.ndarray:
    """A prepared building's true roof as a relative height field: (h - eave) / (top - eave), in 0..1.

    A roof with no rise (flat, no parapet) is all eave: 0.
    """
    eave, top = building_levels(item)
    height = item["roof_height"].astype(np.float64)
    if top - eave <= MIN_RISE:
        return np.zeros_like(height)
    return np.clip((height - eave) / (top - eave), 0.0, 1.0)
