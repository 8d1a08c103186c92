"""The block's plan: each footprint checked and given its windows of the orthophoto, once, in the main process.

A :class:`BuildingPlan` holds no pixels: the windows it names (the crop the networks see, the shadow's and the
lean's reach) are cut in the worker that reconstructs it (:func:`cut`), as views of the one orthophoto, so the
block's memory does not grow with its buildings.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..errors import EngineError
from ..geo.footprints import clean_polygon, rasterise
from ..heights.reading import HeightWindow
from ..heights.rule import building_heights, roof_half_span
from ..settings import MARGIN_SHARE
from .store import record

MIN_PIXELS = 64  # a footprint smaller than this many pixels is too small to reconstruct
PLAUSIBLE_AREA = (10.0, 10000.0)  # square metres: footprints outside are built but warned of
LEAN_MARGIN_M = 2.0  # ground read around the lean of the tallest building looked for
EDGE_SHARE = 0.999  # a footprint with less of its area inside the image is cut by its edge


def window(low, high, margin: float, shape) -> tuple:
    """(col0, row0, col1, row1): the pixel bounds ``low``..``high`` (col, row) grown by ``margin`` pixels,
    clipped to an image of ``shape``."""
    height, width = shape[:2]
    return (max(int(math.floor(low[0] - margin)), 0), max(int(math.floor(low[1] - margin)), 0),
            min(int(math.ceil(high[0] + margin)), width), min(int(math.ceil(high[1] + margin)), height))


def window_mask(polygon, photo, bounds) -> np.ndarray:
    """The footprint's mask in the orthophoto's window ``bounds`` (col0, row0, col1, row1), rasterised over the
    polygon's own bounds only: a shadow's or a lean's window is mostly ground."""
    col0, row0, col1, row1 = bounds
    found = np.zeros((row1 - row0, col1 - col0), dtype=bool)
    pixels = photo.to_pixels(np.asarray(polygon.exterior.coords)[:, :2])
    low = np.maximum(np.floor(pixels.min(axis=0)).astype(int), (col0, row0))
    high = np.minimum(np.ceil(pixels.max(axis=0)).astype(int), (col1, row1))
    if (high > low).all():
        found[low[1] - row0:high[1] - row0, low[0] - col0:high[0] - col0] = rasterise(
            polygon, photo.to_pixels, tuple(low), (high[1] - low[1], high[0] - low[0]))
    return found


def union(*windows) -> tuple:
    """The smallest window holding every one given (None: not given)."""
    given = np.array([bounds for bounds in windows if bounds is not None])
    return (*map(int, given[:, :2].min(axis=0)), *map(int, given[:, 2:].max(axis=0)))


def within(inner: tuple, outer: tuple) -> tuple:
    """``inner`` in the pixels of ``outer`` (both orthophoto windows)."""
    return inner[0] - outer[0], inner[1] - outer[1], inner[2] - outer[0], inner[3] - outer[1]


def photo_area(photo, bounds):
    """The window ``bounds`` (col0, row0, col1, row1) of the orthophoto as a box in its CRS."""
    from shapely.geometry import box

    col0, row0, col1, row1 = bounds
    a, _, c, _, e, f = photo.transform
    return box(min(c + a * col0, c + a * col1), min(f + e * row0, f + e * row1),
               max(c + a * col0, c + a * col1), max(f + e * row0, f + e * row1))


class Footprints:
    """The run's footprints, to find the other buildings in one building's shadow window: a shadow that runs
    into a neighbour ends on its lit roof (engine.heights.shadows.read_shadow's ``others``)."""

    def __init__(self, found):
        from shapely import STRtree

        self.polygons = {index: polygon for index, footprint in enumerate(found)
                         if (polygon := clean_polygon(footprint.geometry)[0]) is not None}
        self.indices = list(self.polygons)
        self.tree = STRtree([self.polygons[index] for index in self.indices])

    def around(self, index: int, photo, bounds) -> list:
        """The footprints but ``index``'s that reach into the orthophoto's window ``bounds``."""
        return [self.polygons[self.indices[int(position)]] for position in self.tree.query(photo_area(photo, bounds))
                if self.indices[int(position)] != index]


def others_mask(polygons, photo, bounds) -> np.ndarray:
    """Where ``polygons`` lie in the orthophoto's window ``bounds``."""
    found = np.zeros((bounds[3] - bounds[1], bounds[2] - bounds[0]), dtype=bool)
    for polygon in polygons:
        found |= window_mask(polygon, photo, bounds)
    return found


@dataclass
class BuildingPlan:
    """One footprint ready to be reconstructed: its windows of the orthophoto (col0, row0, col1, row1) and what
    its heights are read from; no pixels."""

    id: str
    index: int
    polygon: object  # shapely, the orthophoto's CRS
    attributes: dict
    centroid: tuple
    reason: str | None  # what cleaning the polygon did
    warnings: list
    crop: tuple  # what the networks see: the footprint's bounds and a margin
    shadow: tuple | None = None  # where its shadow is read, with the sun known
    lean: tuple | None = None  # where its roof's lean is read, off nadir
    neighbours: list = field(default_factory=list)  # the other footprints in its shadow's window
    surface: object = None  # engine.heights.rule.SurfaceReading: what the surface model says, where one is given
    # the surface model's roof over the crop (metres per pixel, 0 off the footprint), where it holds the roof densely
    # enough (engine.heights.surface.SurfaceModel.roof_raster): a window the size of the crop, never the model
    surface_roof: np.ndarray | None = None

    @property
    def window(self) -> tuple:
        """The one window its pixels are cut in."""
        return union(self.crop, self.shadow, self.lean)


def plan_building(footprint, index: int, photo, settings, cues=None, footprints: Footprints | None = None,
                  surface_model=None):
    """A BuildingPlan, or the record of a footprint that cannot be reconstructed (skipped or failed) and why.
    A footprint the image's edge cuts is planned as its part inside the image, warned of ("cut by the image
    edge"), or skipped with ``settings.skip_edge``.
    With ``cues`` (``engine.batch.cues.BlockCues``) whose sun is known, the shadow's window is planned (and the
    lean's, with the view), with the other ``footprints`` there; with ``surface_model``
    (``engine.heights.surface``) its reading of the footprint (a window of the model: cheap, so read here).
    Bad user values or attributes fail here, before any network runs."""
    from shapely.geometry import box

    polygon, notes = clean_polygon(footprint.geometry)
    if polygon is None:
        return record(footprint.id, "failed", footprint.problem or notes, warnings=footprint.warnings)
    warnings = list(footprint.warnings)
    low, high = PLAUSIBLE_AREA
    if not low <= polygon.area <= high:
        warnings.append(f"footprint of {polygon.area:.6g} m² is outside the plausible {low:g}..{high:g} m²")
    centroid = (float(polygon.centroid.x), float(polygon.centroid.y))
    clipped = polygon.intersection(box(*photo.bounds))  # what the image shows of it
    inside = clipped.area / polygon.area if polygon.area > 0 else 0.0
    if inside <= 0:
        return record(footprint.id, "skipped", "outside the image", centroid=centroid, warnings=warnings)
    if inside < EDGE_SHARE:
        if settings.skip_edge:
            return record(footprint.id, "skipped", f"cut by the image edge ({inside:.0%} inside; --skip-edge)",
                          centroid=centroid, warnings=warnings)
        # The part inside, its largest where a concave footprint leaves several.
        parts = [part for part in getattr(clipped, "geoms", [clipped]) if part.geom_type == "Polygon" and part.area]
        polygon = max(parts, key=lambda part: part.area)
        centroid = (float(polygon.centroid.x), float(polygon.centroid.y))
        warnings.append(f"cut by the image edge: {inside:.0%} of the footprint is inside, that part reconstructed"
                        + (f" (the largest of its {len(parts)} parts)" if len(parts) > 1 else ""))
    pixels = photo.to_pixels(np.asarray(polygon.exterior.coords)[:, :2])
    low, high = pixels.min(axis=0), pixels.max(axis=0)
    margin = settings.margin if settings.margin is not None else MARGIN_SHARE * float((high - low).max())
    crop = window(low, high, margin, photo.rgb.shape)
    mask = crop_mask(polygon, photo, crop)
    if mask.sum() < MIN_PIXELS:
        return record(footprint.id, "skipped", f"too small to reconstruct ({int(mask.sum())} pixels, at least "
                      f"{MIN_PIXELS})", centroid=centroid, warnings=warnings)
    try:
        building_heights(roof_half_span(mask, photo.gsd), settings.eave_height, settings.ridge_height,
                         settings.storeys, footprint.attributes, settings.fields)
    except EngineError as error:
        return record(footprint.id, "failed", str(error), centroid=centroid, warnings=warnings)
    plan = BuildingPlan(footprint.id, index, polygon, footprint.attributes, centroid, notes, warnings, crop)
    if surface_model is not None:
        plan.surface = surface_model.read(polygon, photo)
        if plan.surface.top is not None:
            plan.surface_roof = surface_model.roof_raster(polygon, photo, crop, mask, plan.surface.top)[0]
    sun = cues.sun if cues is not None else None
    if sun is not None:
        from ..heights.shadows import reading_window

        plan.shadow = reading_window((low[0], low[1], high[0], high[1]), sun, photo.gsd, margin, photo.rgb.shape)
        plan.neighbours = footprints.around(index, photo, plan.shadow) if footprints is not None else []
        if cues.view is not None:
            plan.lean = lean_window(low, high, photo, cues.view)
    return plan


def lean_window(low, high, photo, view) -> tuple:
    """The window that holds a roof's lean off its footprint (pixel bounds ``low``..``high``) up to the lean of
    the tallest building read."""
    from ..heights.lean import COMPARED_M, TALLEST_LEAN_M

    reach = max(TALLEST_LEAN_M * math.tan(math.radians(view.off_nadir_deg or 0.0)), COMPARED_M) + LEAN_MARGIN_M
    return window(np.asarray(low), np.asarray(high), reach / photo.gsd, photo.rgb.shape)


def crop_mask(polygon, photo, crop: tuple) -> np.ndarray:
    """The footprint's mask over the networks' crop."""
    col0, row0, col1, row1 = crop
    return rasterise(polygon, photo.to_pixels, (col0, row0), (row1 - row0, col1 - col0))


@dataclass
class BuildingPixels:
    """A planned building's pixels, cut once from the orthophoto: the networks' crop and mask, and the window
    its heights are read in."""

    crop: np.ndarray
    mask: np.ndarray
    heights: HeightWindow


def cut(plan: BuildingPlan, photo) -> BuildingPixels:
    """The plan's pixels: views of the orthophoto (no copy), the footprint rasterised over them."""
    outer = plan.window
    col0, row0, col1, row1 = outer
    rgb = photo.rgb[row0:row1, col0:col1]
    others = others_mask(plan.neighbours, photo, outer) if plan.shadow is not None else None
    heights = HeightWindow(rgb, window_mask(plan.polygon, photo, outer), others,
                           within(plan.shadow, outer) if plan.shadow is not None else None,
                           within(plan.lean, outer) if plan.lean is not None else None)
    c0, r0, c1, r1 = within(plan.crop, outer)
    return BuildingPixels(rgb[r0:r1, c0:c1], crop_mask(plan.polygon, photo, plan.crop), heights)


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
