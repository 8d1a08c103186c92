"""The sun solved from a surface model's cast shadows, for the buildings of an orthophoto the model does not cover.

Where a DSM (a LiDAR cloud, an nDSM with a DTM) covers part of the orthophoto, the shadows its heights cast are
computed for every candidate sun and compared with the photo's dark pixels; the sun whose shadow map matches best
is the image's (:func:`solve_surface_sun`). The match is the point-biserial correlation, over the model's ground
cells (below ``ROOF_FLOOR_M``: roofs' own colours say little of shade), between lying in the computed shadow and
the photo's darkness there; suns on a grid (azimuth every ``COARSE_AZIMUTH_DEG``, elevation every
``COARSE_ELEVATION_DEG``), then refined around the best by 2 and by 1 degree. A weak match (under
``MIN_SCORE``: an overcast photo, a model and a photo of different seasons, a model of flat ground) is refused with
the reason. The elevation is the less certain angle: a neighbour sun 12 degrees lower often scores close
(``../shared/realworld/README.md``), so the fit says the best score so far from it (``rival_score``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from .shadows import MAX_ELEVATION_DEG, luminance, shadow_direction
from .surface import ROOF_FLOOR_M, apply

COARSE_AZIMUTH_DEG = 10.0
COARSE_ELEVATION_DEG = 5.0
ELEVATIONS = (20.0, MAX_ELEVATION_DEG)  # the range searched: lower suns' shadows leave a block; higher: no shadow
MIN_SCORE = 0.2  # correlation below this: the model's shadows are not the photo's
MIN_SHADED_CELLS = 50  # fewer ground cells in shadow for the best sun: too little to tell a sun
RIVAL_ELEVATION_DEG = 12.0  # the rival: the best sun at least this far in elevation from the solved one
TALLEST_M = 40.0  # shadows are cast by heights up to this


@dataclass(frozen=True)
class SurfaceSun:
    """The sun the model's shadows show (degrees; None with ``reason`` where refused), its match ``score``
    (correlation), the best score at least ``RIVAL_ELEVATION_DEG`` of elevation away, and the ground cells
    compared."""

    azimuth_deg: float | None
    elevation_deg: float | None
    score: float
    rival_score: float | None = None
    cells: int = 0
    reason: str | None = None


def cast_shadow(heights: np.ndarray, cell_m: float, azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Where the surface ``heights`` (metres, a north-up grid of ``cell_m``; NaN as 0) shade the surface: a cell
    is in shadow when some cell towards the sun stands above the sun's ray through it."""
    surface = np.nan_to_num(heights, nan=0.0).astype(np.float32)
    toward_sun = -shadow_direction(azimuth_deg)  # (column, row) per cell step
    rise = math.tan(math.radians(elevation_deg)) * cell_m  # the ray's rise per cell towards the sun
    steps = int(min(math.ceil((float(surface.max()) if surface.size else 0.0) / max(rise, 1e-6)),
                    math.ceil(TALLEST_M / max(rise, 1e-6))))
    shaded = np.zeros(surface.shape, bool)
    for step in range(1, steps + 1):
        # the cell ``step`` cells towards the sun, lowered by the ray's rise over that distance
        dx, dy = toward_sun * step
        shift = np.float32([[1, 0, -dx], [0, 1, -dy]])
        caster = cv2.warpAffine(surface, shift, surface.shape[::-1], flags=cv2.INTER_NEAREST,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
        shaded |= caster - step * rise > surface + 0.1
    return shaded


def darkness_on_grid(photo, shape, transform) -> np.ndarray:
    """The photo's darkness (minus luminance) at each grid cell's centre, averaged over about a cell (NaN off
    the photo)."""
    lum = luminance(photo.rgb)
    cell = abs(transform[0])
    if cell > photo.gsd:
        lum = cv2.GaussianBlur(lum, (0, 0), 0.5 * cell / photo.gsd)
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    x, y = apply(transform, cols + 0.5, rows + 0.5)
    a, _, c, _, e, f = photo.transform[:6]
    pixel_cols, pixel_rows = (x - c) / a - 0.5, (y - f) / e - 0.5
    sampled = cv2.remap(lum, pixel_cols.astype(np.float32), pixel_rows.astype(np.float32), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))
    return -sampled


def match_score(shaded: np.ndarray, darkness: np.ndarray, ground: np.ndarray) -> float:
    """The point-biserial correlation between lying in ``shaded`` and ``darkness``, over ``ground`` cells."""
    inside, value = shaded[ground], darkness[ground]
    share = inside.mean() if inside.size else 0.0
    if not 0 < share < 1:
        return 0.0
    spread = value.std()
    if spread <= 0:
        return 0.0
    return float((value[inside].mean() - value[~inside].mean()) / spread * math.sqrt(share * (1 - share)))


def solve_surface_sun(heights: np.ndarray, transform, photo) -> SurfaceSun:
    """The sun whose cast shadows of the model's ``heights`` (metres above the ground, a north-up grid in the
    photo's CRS, ``transform`` cell -> CRS, NaN without data) best match the orthophoto ``photo``'s dark
    pixels (module docstring)."""
    cell = abs(float(transform[0]))
    darkness = darkness_on_grid(photo, heights.shape, transform)
    ground = np.isfinite(heights) & (np.nan_to_num(heights, nan=np.inf) < ROOF_FLOOR_M) & np.isfinite(darkness)
    if ground.sum() < 2 * MIN_SHADED_CELLS:
        return SurfaceSun(None, None, 0.0, reason=f"the surface model shows too little ground on the orthophoto "
                                                  f"({int(ground.sum())} cells) to solve the sun from its shadows")
    scores: dict = {}

    def score(azimuth, elevation):
        key = (round(azimuth % 360.0, 3), round(elevation, 3))
        if key not in scores:
            scores[key] = match_score(cast_shadow(heights, cell, *key), darkness, ground)
        return scores[key]

    low, high = ELEVATIONS
    for azimuth in np.arange(0.0, 360.0, COARSE_AZIMUTH_DEG):
        for elevation in np.arange(low, high + 0.01, COARSE_ELEVATION_DEG):
            score(azimuth, elevation)
    best = max(scores, key=scores.get)
    for step in (2.0, 1.0):  # refine around the best by 2 then 1 degree
        azimuth, elevation = best
        for d_azimuth in (-2 * step, -step, 0.0, step, 2 * step):
            for d_elevation in (-2 * step, -step, 0.0, step, 2 * step):
                if low <= elevation + d_elevation <= high:
                    score(azimuth + d_azimuth, elevation + d_elevation)
        best = max(scores, key=scores.get)
    azimuth, elevation = best
    found = scores[best]
    rivals = [value for (a, e), value in scores.items() if abs(e - elevation) >= RIVAL_ELEVATION_DEG]
    rival = max(rivals) if rivals else None
    shaded = int((cast_shadow(heights, cell, azimuth, elevation) & ground).sum())
    if found < MIN_SCORE or shaded < MIN_SHADED_CELLS:
        return SurfaceSun(None, None, found, rival, int(ground.sum()),
                          reason=f"the surface model's shadows match the photo's dark pixels too weakly to tell the "
                                 f"sun (score {found:.2f} at {azimuth:.0f}°/{elevation:.0f}°, at least {MIN_SCORE}; "
                                 f"{shaded} ground cells shaded): give --sun-azimuth and --sun-elevation")
    return SurfaceSun(float(azimuth), float(elevation), found, rival, int(ground.sum()))


def model_sun(model, photo) -> SurfaceSun:
    """The sun from an opened surface model (``engine.heights.surface.open_surface_model``) over the photo."""
    from shapely.geometry import box

    grid = model.roof_grid(box(*photo.bounds))
    if grid is None:
        return SurfaceSun(None, None, 0.0, reason="the surface model does not cover the orthophoto")
    heights, _, transform = grid
    heights = np.asarray(heights, dtype=np.float64)
    if model.name == "LiDAR cloud":  # its grid holds the buildings' points: a cell without one is ground
        heights = np.nan_to_num(heights, nan=0.0)
    return solve_surface_sun(heights, tuple(transform)[:6], photo)


def given_surface_sun(given: dict, photo, settings, footprints=()) -> dict:
    """``given`` (``engine.heights.sun.given_sun``'s, neither angle known) with both from the surface model of
    ``settings`` (``ndsm``, ``dsm`` + ``dtm``, ``lidar``) where one is given: "from" "surface model" and the match's
    ``surface_sun_score``; where the match is refused, its reason as ``surface_sun_why``. As it is without a model.
    Where the model gives every one of ``footprints`` (polygons in the photo's CRS) its heights, the image is
    read for none of them: the sun is not solved (it costs more than the block's reconstruction up to a hundred
    buildings), and ``surface_sun_why`` says so."""
    from .surface import open_surface_model, surface_files

    files = surface_files(getattr(settings, "ndsm", None), getattr(settings, "dsm", None),
                          getattr(settings, "dtm", None), getattr(settings, "lidar", None))
    if not files:
        return given
    model = open_surface_model(files, photo.crs, photo.bounds)
    try:
        if footprints and all(model.read(polygon, photo).reason is None for polygon in footprints):
            return {**given, "surface_sun_why": "the surface model gives every building its heights: no sun is "
                                                "needed"}
        fit = model_sun(model, photo)
    finally:
        model.close()
    facts = {**given, "surface_sun_score": round(fit.score, 3)}
    if fit.rival_score is not None:
        facts["surface_sun_rival_score"] = round(fit.rival_score, 3)
    if fit.reason is not None:
        return {**facts, "surface_sun_why": fit.reason}
    return {**facts, "azimuth_deg": fit.azimuth_deg, "azimuth_from": "surface model",
            "elevation_deg": fit.elevation_deg, "elevation_from": "surface model"}
