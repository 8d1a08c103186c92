"""A footprint mask turned into simplified outline polygons, holes kept, right angles kept.

The mask's outlines (``cv2.findContours`` with RETR_CCOMP, so courtyards come
back as holes) are simplified with Douglas-Peucker, then every edge within
``snap_degrees`` of the building's dominant orientation (or of its right
angle) is turned onto it; consecutive edges that end up parallel are joined
or linked by a perpendicular step. Where the snapped outline strays from the
simplified one (a round or odd-angled building), the simplified one is kept.
Polygons are returned in the building frame (x = column, y = -row, units of
``pixel_size``), exteriors counter-clockwise seen from above.
"""
from __future__ import annotations

import cv2
import numpy as np
import shapely
import shapely.affinity
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.polygon import orient

SNAP_DEGREES = 15.0  # edges this close to the dominant orientation (mod 90 degrees) are snapped onto it
SNAP_MIN_IOU = 0.95  # the snapped outline must overlap the simplified one this well, or it is not used


def dominant_orientation(runs) -> float:
    """The building's main direction (radians, in [0, pi/2)) from the outline's straight runs of points.

    Each run's principal axis counts with its squared length (long sides
    decide, not corner chamfers), averaged on the circle of angles mod 90 degrees.
    """
    sin = cos = 0.0
    for run in runs:
        centred = run - run.mean(axis=0)
        _, spread, axes = np.linalg.svd(centred, full_matrices=False)
        angle = np.arctan2(axes[0, 1], axes[0, 0])
        weight = float(np.ptp(centred @ axes[0])) ** 2
        sin += weight * np.sin(4 * angle)
        cos += weight * np.cos(4 * angle)
    return float(np.arctan2(sin, cos) / 4.0) % (np.pi / 2)


def _intersect(p, d, q, e):
    """Intersection of the lines p + s d and q + t e (None when parallel)."""
    cross = d[0] * e[1] - d[1] * e[0]
    if abs(cross) < 1e-9:
        return None
    s = ((q[0] - p[0]) * e[1] - (q[1] - p[1]) * e[0]) / cross
    return p + s * d


def snap_ring(ring: np.ndarray, theta: float, snap_degrees: float = SNAP_DEGREES, traced=None) -> np.ndarray:
    """A closed ring (N, 2, not repeated) with near-dominant edges turned onto theta + k 90 degrees.

    ``traced[i]``, when given, holds the outline's own points along edge i: a
    snapped edge then runs through their mean, not through the two corners
    Douglas-Peucker happened to keep (which sit up to a pixel off the side).
    """
    count = len(ring)
    lines = []  # (point on line, unit direction, snapped, length)
    for index in range(count):
        start, end = ring[index], ring[(index + 1) % count]
        edge = end - start
        length = float(np.hypot(*edge))
        if length < 1e-9:
            continue
        angle = np.arctan2(edge[1], edge[0])
        k = np.round((angle - theta) / (np.pi / 2))
        target = theta + k * np.pi / 2
        if abs(angle - target) <= np.radians(snap_degrees):
            anchor = (start + end) / 2 if traced is None else traced[index].mean(axis=0)
            lines.append((anchor, np.array([np.cos(target), np.sin(target)]), True, length))
        else:
            lines.append((start, edge / length, False, length))
    # Join runs of consecutive parallel snapped lines into one (length-weighted offset) when they nearly coincide.
    merged = []
    for line in lines:
        if merged and merged[-1][2] and line[2] and abs(np.dot(merged[-1][1], line[1])) > 0.999:
            point, direction, _, length = merged[-1]
            normal = np.array([-direction[1], direction[0]])
            gap = float(np.dot(line[0] - point, normal))
            if abs(gap) < 1.0:  # within a pixel: the same edge, broken by simplification
                total = length + line[3]
                merged[-1] = (point + normal * gap * line[3] / total, direction, True, total)
                continue
        merged.append(line)
    if len(merged) > 2 and merged[0][2] and merged[-1][2] and abs(np.dot(merged[0][1], merged[-1][1])) > 0.999:
        normal = np.array([-merged[0][1][1], merged[0][1][0]])
        if abs(float(np.dot(merged[-1][0] - merged[0][0], normal))) < 1.0:
            merged[0] = (merged[0][0], merged[0][1], True, merged[0][3] + merged[-1][3])
            merged.pop()
    vertices = []
    for index, (point, direction, _, _) in enumerate(merged):
        previous = merged[index - 1]
        corner = _intersect(previous[0], previous[1], point, direction)
        if corner is None:  # parallel but offset: a perpendicular step between them
            normal = np.array([-direction[1], direction[0]])
            foot = previous[0] + np.dot(point - previous[0], previous[1]) * previous[1]
            vertices.append(foot)
            vertices.append(foot + normal * np.dot(point - foot, normal))
        else:
            vertices.append(corner)
    return np.array(vertices)


def _valid_polygons(geometry) -> list[Polygon]:
    geometry = shapely.make_valid(geometry) if not geometry.is_valid else geometry
    if isinstance(geometry, Polygon):
        return [geometry] if not geometry.is_empty else []
    return [part for part in getattr(geometry, "geoms", []) if isinstance(part, Polygon) and not part.is_empty]


def outline_polygons(mask: np.ndarray, pixel_size: float = 1.0, tolerance_px: float = 1.5,
                     snap_degrees: float = SNAP_DEGREES, min_area_px: float = 16.0) -> list[Polygon]:
    """The mask's parts as simplified polygons (holes kept) in the building frame, largest first.

    ``tolerance_px`` is how far (source pixels) the simplified outline may stray
    from the mask's; parts and holes smaller than ``min_area_px`` pixels are dropped.
    """
    mask = np.ascontiguousarray(np.asarray(mask, dtype=np.uint8))
    contours, hierarchy = cv2.findContours(mask, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
    if hierarchy is None:
        return []
    hierarchy = hierarchy[0]

    def simplified(index):
        """Douglas-Peucker corners (pixel centres; the half-pixel outward buffer below brings the outline to
        the pixels' edges) and, per simplified edge, the traced outline points it stands for."""
        traced = contours[index][:, 0, :]
        corners = cv2.approxPolyDP(contours[index], tolerance_px, True)[:, 0, :]
        if len(corners) < 3:
            return None
        where = {tuple(point): i for i, point in enumerate(traced)}
        positions = [where[tuple(point)] for point in corners]
        runs = []
        for start, end in zip(positions, positions[1:] + positions[:1]):
            run = traced[start:end + 1] if end > start else np.concatenate([traced[start:], traced[:end + 1]])
            runs.append(run.astype(np.float64) + 0.5)
        return corners.astype(np.float64) + 0.5, runs

    pieces = []
    for index, (_, _, child, parent) in enumerate(hierarchy):
        if parent != -1 or cv2.contourArea(contours[index]) < min_area_px:
            continue
        exterior = simplified(index)
        if exterior is None:
            continue
        rings = [exterior]
        while child != -1:
            if cv2.contourArea(contours[child]) >= min_area_px:
                hole = simplified(child)
                if hole is not None:
                    rings.append(hole)
            child = hierarchy[child][0]
        plain = Polygon(rings[0][0], [corners for corners, _ in rings[1:]])
        theta = dominant_orientation([run for _, runs in rings for run in runs])
        snapped_rings = [snap_ring(corners, theta, snap_degrees, runs) for corners, runs in rings]
        snapped = Polygon(snapped_rings[0], snapped_rings[1:])
        chosen = plain
        if snapped.is_valid and plain.is_valid and plain.area > 0:
            overlap = snapped.intersection(plain).area / max(snapped.union(plain).area, 1e-9)
            if overlap >= SNAP_MIN_IOU:
                chosen = snapped
        for part in _valid_polygons(chosen):
            grown = part.buffer(0.5, join_style="mitre", mitre_limit=3.0)
            pieces.extend(_valid_polygons(grown))
    frame = [orient(shapely.affinity.scale(piece, pixel_size, -pixel_size, origin=(0, 0)), 1.0)
             for piece in pieces if piece.area >= min_area_px]
    return sorted(frame, key=lambda piece: -piece.area)


def as_polygons(geometry) -> list[Polygon]:
    """The polygons of a Polygon or MultiPolygon (anything else: none)."""
    if isinstance(geometry, Polygon):
        return [geometry]
    if isinstance(geometry, MultiPolygon):
        return list(geometry.geoms)
    return []
