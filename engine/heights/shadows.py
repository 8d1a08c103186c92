"""A building's eave and top heights in metres read from its cast shadow, and the sun's azimuth from shadows.

The sun is given as (azimuth, elevation) in degrees: the azimuth clockwise from north, north being image up
(minus rows), east image right (plus columns), as the Blender generator places its sun
(``engine.data.synthetic``, ``aim2pc_addon.datagen.scene.add_sun_and_sky``). A point at height h casts its
shadow on flat ground h / tan(elevation) away from it, along the azimuth plus 180 degrees: in the image,
along (column, row) = (-sin azimuth, cos azimuth).

:func:`read_shadow` turns the crop so that the shadow falls straight down its rows; each column is then a
ray along the shadow. On each ray, past the footprint's last pixel, it walks the dark band (pixels darker
than the geometric mean of the lit ground and the ground just beyond the outline; a lit rim of up to
``RIM_M`` is skipped) to where lit ground starts. The shadow's far end on a ray lies where the farthest-casting point of the building on
that ray throws it: max over the ray's footprint points q of (q + (eave + rise(q)) / tan(elevation)). The
roof's rise is modelled as the hip-roof prior's, ``slope`` times the distance to the outline (0 for a flat
roof), and the eave and slope are fitted to every ray at once (the eave as the median over rays of what each
ray says for a slope, the slope as the one whose rays agree best). A roof that is less steep than the sun
casts no shadow beyond its eaves' (its ridge's shadow falls on the roof), so the shadow bounds the slope
from above only; then the rise is the default's (``engine.heights.rule.default_roof_rise``) clipped to
what the shadow allows, and ``top_cue`` says so.

:func:`solve_sun_azimuth` finds one azimuth for many buildings of one image: the direction along which each
footprint, swept by some length, best matches the dark pixels around it (correlation), summed over buildings.
The elevation cannot be told from the height by shadows alone: it comes from the user or from the date,
time and place (:mod:`engine.heights.sun`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import EngineError
from .rule import ImageReading, default_roof_rise

MIN_ELEVATION_DEG = 5.0  # below this, shadows are longer than any crop and smeared
MAX_ELEVATION_DEG = 80.0  # above this, a shadow is a pixel or two wide at any GSD users bring
MIN_CONTRAST = 0.75  # ground beyond the outline must be this much darker than lit ground (ratio) to be a shadow
MIN_RAYS = 5
MAX_CENSORED_SHARE = 0.4  # more rays than this reaching the crop's edge in shadow: the shadow leaves the crop
SLOPES = np.tan(np.radians(np.arange(0.0, 50.1, 2.5)))  # roof slopes tried (rise per metre inward): pitches to 50°
SLOPE_TOLERANCE_PX = 0.75  # slopes whose rays agree to within this of the best (median residual) fit as well
RIM_M = 1.0  # lit ground (or roof) this wide may lie between a footprint and its shadow: the footprint is off
READ_GSD_M = 0.15  # finer crops are read at this pixel size
NEIGHBOUR_SHADOW = "the shadow falls on a neighbouring building"
LIT_GAP_M = 0.6  # a shadow ends where this much lit ground follows (shorter gaps: noise, a thin lit object)
# What the block contradicts (the reading falls back to the default, the reason recorded): on real towns a sun
# that is plausible but not the image's, a street canyon or a neighbour's shadow read as the building's own put
# its tops 9-12 m off where the default is 3.6 m (#38).
SHADED_SURROUNDINGS = 0.85  # the sun side's ground at most this bright against the shadow side's: all is shade
# The sun side's brightness is this percentile of its ground: a neighbour that shades part of it leaves the rest
# lit, where a street canyon shades all of it
SUN_SIDE_PERCENTILE = 75
SHED_AREA_M2 = 30.0  # footprints larger than a garden shed have walls a person stands under ...
MIN_WALL_M = 2.0  # ... this tall: a lower eave read on one is a shadow cut short
EDGE_PX = 1.0  # a shadow's end is placed to about a pixel (the threshold, the mixed pixel), whatever the rays say


@dataclass(frozen=True)
class Sun:
    """Azimuth clockwise from north (image up), elevation above the horizon, degrees."""

    azimuth_deg: float
    elevation_deg: float | None = None


def shadow_direction(azimuth_deg: float) -> np.ndarray:
    """The unit (column, row) step along which shadows fall for a sun at this azimuth."""
    angle = math.radians(azimuth_deg)
    return np.array([-math.sin(angle), math.cos(angle)])


def luminance(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb, dtype=np.float32)
    return rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114


class AlongShadow:
    """A crop resampled so that rows run along the shadow (row r + 1 is one pixel farther along it) and
    columns across; ``warp`` resamples any map of the crop the same way (outside the crop: NaN)."""

    def __init__(self, shape, azimuth_deg: float):
        height, width = shape[:2]
        self.size = int(math.ceil(math.hypot(height, width))) + 2
        along = shadow_direction(azimuth_deg)
        across = np.array([along[1], -along[0]])
        centre_in, centre_out = np.array([(width - 1) / 2.0, (height - 1) / 2.0]), (self.size - 1) / 2.0
        offset = centre_in - centre_out * (across + along)
        # output (u, v) samples the crop at centre_in + (u - c) * across + (v - c) * along
        self.matrix = np.array([[across[0], along[0], offset[0]], [across[1], along[1], offset[1]]])

    def warp(self, image: np.ndarray, nearest: bool = False) -> np.ndarray:
        flags = (cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR) | cv2.WARP_INVERSE_MAP
        return cv2.warpAffine(np.asarray(image, dtype=np.float32), self.matrix, (self.size, self.size), flags=flags,
                              borderMode=cv2.BORDER_CONSTANT, borderValue=float("nan"))


def inside_distance(mask: np.ndarray) -> np.ndarray:
    """Pixels from each mask pixel's centre to the outline (0 outside)."""
    distance = cv2.distanceTransform(np.pad(mask.astype(np.uint8), 1), cv2.DIST_L2, 5)[1:-1, 1:-1]
    return np.maximum(distance - 0.5, 0.0)


def check_crop(rgb, mask, gsd: float, reader: str) -> tuple:
    """An RGB crop and its building mask as a reader (``reader``: "the shadow reader", "the lean reader")
    takes them, or one EngineError naming what is wrong."""
    rgb, mask = np.asarray(rgb), np.asarray(mask).astype(bool)
    if rgb.ndim != 3 or rgb.shape[2] < 3:
        raise EngineError(f"{reader} takes an RGB crop (H, W, 3), not an array of shape {rgb.shape}")
    if mask.shape != rgb.shape[:2]:
        raise EngineError(f"the building mask {mask.shape} must have the crop's size {rgb.shape[:2]}: give a mask "
                          f"at the crop's resolution")
    if not (math.isfinite(gsd) and gsd > 0):
        raise EngineError(f"{reader} needs the ground sampling distance in metres per pixel, not {gsd}")
    return rgb[..., :3], mask


def check_inputs(rgb, mask, gsd: float, sun: Sun) -> tuple:
    rgb, mask = check_crop(rgb, mask, gsd, "the shadow reader")
    if sun.elevation_deg is None or not math.isfinite(sun.elevation_deg) or not 0 < sun.elevation_deg < 90:
        raise EngineError(f"the sun's elevation must be given in degrees above the horizon (0..90), not "
                          f"{sun.elevation_deg}: use --sun-elevation or --sun-time")
    if not math.isfinite(sun.azimuth_deg):
        raise EngineError(f"the sun's azimuth must be a number of degrees clockwise from north, not "
                          f"{sun.azimuth_deg}")
    return rgb, mask


def coarsened(rgb, mask, gsd: float, coarsest: float) -> tuple:
    """The crop and its mask brought to ``coarsest`` metres per pixel where finer (area averaging; a pixel is
    in the mask when over half of it was), with their pixel size and the new (width, height), or None where
    nothing changed."""
    if gsd >= coarsest:
        return rgb, mask, gsd, None
    scale = gsd / coarsest
    size = (max(int(round(mask.shape[1] * scale)), 1), max(int(round(mask.shape[0] * scale)), 1))
    return (cv2.resize(rgb, size, interpolation=cv2.INTER_AREA),
            cv2.resize(mask.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.5,
            gsd * mask.shape[1] / size[0], size)


def shadow_ends(lum: np.ndarray, last: np.ndarray, threshold: float, rim: int, gap: int) -> tuple:
    """Per ray (a column of ``lum``, rows along the shadow; ``last``: the footprint's last row on it): whether
    a shadow starts within ``rim`` rows past the footprint, where it gives way to ``gap`` lit rows (a row,
    to a tenth of a pixel), and whether it reaches the crop's edge first (censored)."""
    rows = np.arange(lum.shape[0])[:, None]
    dark_pixel = (rows > last) & (rows <= last + rim) & (lum <= threshold)
    shaded = dark_pixel.any(axis=0)  # rays with no shadow by the outline tell nothing (a tree, a lit wall)
    start = np.where(shaded, np.argmax(dark_pixel, axis=0), last + 1)
    lit_pixel = (lum > threshold) | ~np.isfinite(lum)
    run = np.cumsum(lit_pixel[::-1], axis=0)[::-1]  # lit pixels from here to the end, for a windowed count
    window = run - np.vstack([run[gap:], np.zeros((gap, lum.shape[1]))])
    ends_here = (rows >= start) & (window >= gap)
    has_end = ends_here.any(axis=0)
    tip = np.where(has_end, np.argmax(ends_here, axis=0), lum.shape[0] - 1)  # the first lit row after it
    ahead = np.clip(tip + np.arange(gap)[:, None], 0, lum.shape[0] - 1)
    censored = shaded & (~has_end | ~np.isfinite(np.take_along_axis(lum, ahead, axis=0)).all(axis=0))
    previous = np.clip(tip - 1, 0, lum.shape[0] - 1)
    before, after = (np.take_along_axis(lum, index[None], axis=0)[0] for index in (previous, tip))
    crossing = np.clip((threshold - before) / np.where(after > before, after - before, 1.0), 0.0, 1.0)
    end = np.where(tip > start, previous + crossing, last + 0.5)  # where the threshold is crossed
    return shaded, end, censored


def swept(mask: np.ndarray, lean_px) -> np.ndarray:
    """The footprint as an off-nadir orthophoto shows the building: moved along its roof's lean (east, north
    pixels), every step of the way from the walls' feet to the eaves (a dilation by that segment, over the
    footprint's bounds grown by the lean only)."""
    east, north = float(lean_px[0]), float(lean_px[1])
    reach = int(math.ceil(max(abs(east), abs(north))))
    rows, cols = np.nonzero(mask)
    if reach == 0 or not len(rows):
        return mask.copy()
    r0, r1 = max(rows.min() - reach, 0), min(rows.max() + reach + 1, mask.shape[0])
    c0, c1 = max(cols.min() - reach, 0), min(cols.max() + reach + 1, mask.shape[1])
    segment = np.zeros((2 * reach + 1, 2 * reach + 1), np.uint8)
    # cv2.dilate takes, at each pixel, the most of the pixels the kernel reaches from it: back along the lean
    cv2.line(segment, (reach, reach), (int(round(reach - east)), int(round(reach + north))), 1)
    seen = mask.copy()
    seen[r0:r1, c0:c1] = cv2.dilate(mask[r0:r1, c0:c1].astype(np.uint8), segment, anchor=(reach, reach),
                                    borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
    return seen


def read_shadow(rgb, mask, gsd: float, sun: Sun, others=None, lean_m=None) -> ImageReading:
    """The eave and top heights (metres above the ground) that the building's cast shadow shows (module
    docstring), each with an uncertainty (one standard deviation, metres); or, with ``reason``, why the
    crop shows none (high or low sun, no dark band beside the outline, a shadow that leaves the crop).
    ``others``: where known, the other buildings' footprints in the crop (bool, the crop's size). Their
    roofs are not ground, and a ray whose shadow runs into one ends on a lit roof, not where the shadow
    would: it is left out. ``lean_m``: in an off-nadir orthophoto, the roof's offset from the footprint
    (east, north metres; ``engine.heights.lean.read_lean``): the building then covers the ground from its
    footprint to its leaning roof, and its shadow is looked for beyond that."""
    rgb, mask = check_inputs(rgb, mask, gsd, sun)
    others = np.zeros_like(mask) if others is None else np.asarray(others).astype(bool)
    if others.shape != mask.shape:
        raise EngineError(f"the other buildings' mask {others.shape} must have the crop's size {mask.shape}")
    others &= ~mask
    # finer pixels add cost, not height: a pixel of 0.15 m is under 0.15 m of height at 45°
    rgb, mask, gsd, size = coarsened(rgb, mask, gsd, READ_GSD_M)
    if size is not None:
        others = cv2.resize(others.astype(np.float32), size, interpolation=cv2.INTER_AREA) > 0.0
    elevation = sun.elevation_deg
    if elevation > MAX_ELEVATION_DEG:
        return ImageReading(None, None, reason=f"the sun is too high ({elevation:.0f}° above the horizon, at most "
                                                f"{MAX_ELEVATION_DEG:.0f}°) for a shadow to show a height")
    if elevation < MIN_ELEVATION_DEG:
        return ImageReading(None, None, reason=f"the sun is too low ({elevation:.0f}°, at least "
                                                f"{MIN_ELEVATION_DEG:.0f}°): shadows are longer than the crop")
    if mask.sum() < 16:
        return ImageReading(None, None, reason="the footprint is too small in this crop to read a shadow")
    seen = swept(mask, np.asarray(lean_m) / gsd) if lean_m is not None else mask
    others &= ~seen
    blurred = cv2.GaussianBlur(luminance(rgb), (0, 0), 1.0)  # render and JPEG noise would cut a shadow's runs
    around = cv2.distanceTransform((~seen).astype(np.uint8), cv2.DIST_L2, 5)
    ring = max(3.0 / gsd, 6.0)  # pixels: the ground around the outline that tells what lit ground looks like
    ground = (around > 1.0) & (around <= ring) & ~others
    if ground.sum() < 20:
        return ImageReading(None, None, reason="the crop holds too little ground around the building to compare "
                                                "its shadow side with the lit ground")
    frame = AlongShadow(mask.shape, sun.azimuth_deg)
    lum = frame.warp(blurred)
    inside = frame.warp(mask) > 0.5
    elsewhere = frame.warp(others) > 0.0
    depth = frame.warp(inside_distance(mask))  # pixels to the outline, inside the footprint
    rows = np.arange(frame.size)[:, None]
    rays = np.flatnonzero(inside.any(axis=0))
    if len(rays) < MIN_RAYS + 2:
        return ImageReading(None, None, reason="the footprint is too narrow across the shadow to read it")
    rays = rays[1:-1]  # the outermost columns graze a corner: their shadow edge is a mixed pixel
    column = inside[:, rays]
    last = frame.size - 1 - np.argmax(column[::-1], axis=0)  # the footprint's: where its shadow is cast from
    covered = (frame.warp(seen) > 0.5)[:, rays] | column  # the building as the view shows it
    first, last_seen = np.argmax(covered, axis=0), frame.size - 1 - np.argmax(covered[::-1], axis=0)
    lum, depth, elsewhere = lum[:, rays], np.nan_to_num(depth[:, rays]), elsewhere[:, rays]
    # Lit ground: the sun side's (never in the building's own shadow), or, where something else shades it (a
    # neighbour, a tree), the brighter quarter of the ground around the building or in the whole crop
    sun_side = (rows < first) & (rows >= first - ring) & np.isfinite(lum) & ~elsewhere
    sun_lit = float(np.percentile(lum[sun_side], SUN_SIDE_PERCENTILE)) if sun_side.sum() >= 10 else None
    lit = max(sun_lit or 0.0,
              float(np.percentile(blurred[ground], 75)), float(np.percentile(blurred[~seen & ~others], 75)))

    rim = max(3, int(round(RIM_M / gsd)))  # a footprint a little off the roof leaves a lit rim before the shadow
    beyond = (rows > last_seen) & (rows <= last_seen + rim + max(2.0, 0.5 / gsd)) & np.isfinite(lum)
    if beyond.sum() < 10:
        return ImageReading(None, None, rays=len(rays), reason="the crop ends at the building's shadow side")
    beyond &= ~elsewhere
    if beyond.sum() < 10:
        return ImageReading(None, None, rays=len(rays), reason=NEIGHBOUR_SHADOW)
    dark = float(np.percentile(lum[beyond], 30))
    if not lit > 0 or dark > MIN_CONTRAST * lit:
        return ImageReading(None, None, reason=f"no dark band on the shadow side (ground there is "
                                                f"{dark / max(lit, 1e-6):.0%} as bright as the lit ground; a "
                                                f"shadow is below {MIN_CONTRAST:.0%}): overcast, or the shadow "
                                                f"falls on something else")
    if sun_lit is not None and dark > SHADED_SURROUNDINGS * sun_lit:
        return ImageReading(None, None, rays=len(rays), reason=f"the ground on the sun's side is as dark as on the "
                                                                f"shadow side ({dark / max(sun_lit, 1e-6):.0%}): the "
                                                                f"dark band is not the building's own shadow (trees, a "
                                                                f"street canyon, a neighbour's shadow, or not this sun)")
    threshold = math.sqrt(lit * dark)

    gap = max(2, int(round(LIT_GAP_M / gsd)))
    shaded, end, censored = shadow_ends(lum, last_seen, threshold, rim, gap)
    # a ray that meets another building before its shadow has ended (and a lit gap passed) says nothing
    blocked = ((rows > last_seen) & (rows <= end[None] + gap) & elsewhere).any(axis=0)
    if (shaded & ~blocked).sum() < MIN_RAYS and blocked.any():
        return ImageReading(None, None, rays=len(rays), reason=NEIGHBOUR_SHADOW)
    shaded, censored = shaded & ~blocked, censored & ~blocked
    shaded_share, censored_share = shaded.sum() / (~blocked).sum(), censored.sum() / (~blocked).sum()
    if shaded_share < 0.5:
        return ImageReading(None, None, rays=len(rays), reason=f"no dark band along most of the shadow side "
                                                                f"({shaded_share:.0%} of rays find one)")
    if censored_share > MAX_CENSORED_SHARE:
        return ImageReading(None, None, rays=len(rays), reason=f"the shadow leaves the crop ({censored_share:.0%} "
                                                                f"of rays reach its edge in shadow): give a wider crop")
    cotangent = 1.0 / math.tan(math.radians(elevation))
    footprint = column & (rows <= last)
    # per slope and ray: where the building's farthest-casting point would throw the shadow, eave aside
    top_row, bottom_row = int(np.flatnonzero(footprint.any(axis=1))[0]), int(last.max()) + 1
    footprint, on_rows = footprint[top_row:bottom_row], rows[top_row:bottom_row] + 0.5
    reach = np.stack([np.max(np.where(footprint, on_rows + slope * cotangent * depth[top_row:bottom_row], -np.inf),
                             axis=0) for slope in SLOPES])
    said = np.where(censored, np.inf, np.where(shaded, end, np.nan))[None] - reach  # eave shadow, pixels, per ray
    eave_lengths = np.nanmedian(said, axis=1)
    spread = np.nanmedian(np.abs(said - eave_lengths[:, None]), axis=1)
    best = int(np.argmin(spread))
    fitting = np.flatnonzero(spread <= spread[best] + SLOPE_TOLERANCE_PX)
    low, high = SLOPES[fitting.min()], SLOPES[fitting.max()]
    open_ended = fitting.min() == 0 or fitting.max() == len(SLOPES) - 1
    span = float(depth.max()) * gsd
    if open_ended or high - low > 0.3:  # the shadow bounds the slope but does not fix it: the default's rise
        # and the eave read with it: where the roof's highest edge casts the shadow (a shed's high wall) the
        # eave a ray says depends on the slope; elsewhere it is the same for every fitting slope
        cue, rise = "prior", float(np.clip(default_roof_rise(span), low * span, high * span))
        index = int(fitting[np.argmin(np.abs(SLOPES[fitting] * span - rise))])
        unbounded = fitting.max() == len(SLOPES) - 1  # every slope fits: the rise is the default's guess
        rise_sigma = max(default_roof_rise(span) / 2.0, 1.0) if unbounded else \
            max(abs(rise - default_roof_rise(span)), (high - low) * span / 2.0, 1.0)
    else:
        cue, index, rise = "shadow", best, float(SLOPES[best]) * span
        rise_sigma = max((high - low) * span / 2.0, 0.05 * span)
    eave_px = float(eave_lengths[index])
    if not math.isfinite(eave_px):
        return ImageReading(None, None, rays=len(rays), reason="the shadow leaves the crop: give a wider crop")
    metres = gsd * math.tan(math.radians(elevation))  # shadow pixels to height metres
    usable = np.isfinite(said[index])  # neither censored nor shadowless
    # The rays' spread is the sigma, not divided by the rays' root: neighbouring rays share the error (the
    # threshold, the ground's texture, the footprint's offset), and on the real sets the divided one covered 4%.
    scatter = 1.4826 * float(spread[index])
    eave = max(eave_px, 0.0) * metres
    area = float(mask.sum()) * gsd * gsd
    if area > SHED_AREA_M2 and eave < MIN_WALL_M:
        return ImageReading(None, None, rays=len(rays), reason=f"its shadow says walls of {eave:.1f} m, implausible "
                                                                f"for a footprint of {area:.0f} m² (over "
                                                                f"{SHED_AREA_M2:.0f} m², walls are at least "
                                                                f"{MIN_WALL_M:.0f} m): a shadow cut short or not its own")
    eave_sigma = math.hypot(scatter, EDGE_PX) * metres
    top = eave + rise
    top_sigma = math.hypot(eave_sigma, rise_sigma)
    return ImageReading(eave, top, eave_sigma, top_sigma, int(usable.sum()), None, cue,
                        math.degrees(math.atan(rise / span)) if span > 0 else 0.0, cues="shadow")


def azimuth_score(darkness: np.ndarray, mask: np.ndarray, ground: np.ndarray, azimuth_deg: float,
                  reach_px: float) -> float:
    """How well the footprint swept along the shadow direction of this azimuth matches the dark pixels
    around it: the best correlation, over sweep lengths up to ``reach_px``, between lying in the sweep and
    darkness (minus luminance), over the ground within ``reach_px`` of the footprint (``ground``: pixels
    from the footprint)."""
    frame = AlongShadow(mask.shape, azimuth_deg)
    darkness = frame.warp(darkness)
    inside = frame.warp(mask) > 0.5
    ground = frame.warp(ground)
    rows = np.arange(frame.size)[:, None]
    last_inside = np.maximum.accumulate(np.where(inside, rows, -10 ** 6), axis=0)
    use = ~inside & np.isfinite(darkness) & (ground <= reach_px)
    if use.sum() < 20:
        return 0.0
    value, behind = darkness[use], (rows - last_inside)[use]  # behind: pixels back along the shadow to the footprint
    value = (value - value.mean()) / (value.std() + 1e-6)
    best = 0.0
    for length in np.geomspace(2.0, max(reach_px, 3.0), 10):
        swept = behind <= length
        share = swept.mean()
        if 0 < share < 1:
            best = max(best, float(value[swept].mean() * math.sqrt(share / (1 - share))))
    return best


@dataclass(frozen=True)
class AzimuthFit:
    azimuth_deg: float
    score: float  # mean correlation of the buildings at the solved azimuth (0: no shadow agrees)
    buildings: int


def solve_sun_azimuth(crops, masks, gsds, reach_m: float = 15.0, coarse_deg: float = 15.0) -> AzimuthFit:
    """One sun azimuth (degrees clockwise from north) for buildings of one image (crops, masks at the crops'
    resolution, their GSDs): the one whose shadows best match the dark ground around every footprint
    (:func:`azimuth_score`, averaged). Each crop is first brought to at least 0.4 m per pixel and at most
    128 pixels a side: shadows are metres long, and the solve stays a second or two for a block."""
    items = []
    for rgb, mask, gsd in zip(crops, masks, gsds):
        rgb, mask = np.asarray(rgb)[..., :3], np.asarray(mask).astype(bool)
        scale = min(1.0, gsd / 0.4, 128.0 / max(mask.shape))
        if scale < 1.0:
            size = (max(int(round(mask.shape[1] * scale)), 8), max(int(round(mask.shape[0] * scale)), 8))
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            mask = cv2.resize(mask.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST).astype(bool)
            gsd = gsd / scale
        if mask.sum() >= 8:
            ground = cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)
            items.append((-luminance(rgb), mask.astype(np.float32), ground, reach_m / gsd))
    if not items:
        raise EngineError("no building is large enough in its crop to solve the sun's azimuth from its shadow: "
                          "give --sun-azimuth")

    def score(azimuth):
        return float(np.mean([azimuth_score(*item[:3], azimuth, item[3]) for item in items]))

    candidates = np.arange(0.0, 360.0, coarse_deg)
    scores = [score(a) for a in candidates]
    centre, step = float(candidates[int(np.argmax(scores))]), coarse_deg / 2.0
    best = max(scores)
    while step > 0.4:  # halve the step around the best
        for azimuth in (centre - step, centre + step):
            value = score(azimuth % 360.0)
            if value > best:
                best, centre = value, azimuth % 360.0
        step /= 2.0
    return AzimuthFit(centre, best, len(items))


MIN_AZIMUTH_SCORE = 0.15  # mean correlation below this: the shadows do not agree on any azimuth
TALLEST_READ_M = 40.0  # the reading crop holds the shadow of a building this tall (taller: "leaves the crop")
MAX_REACH_PX = 800  # and at most this many pixels of it


def image_sun(given: dict, crops, masks, gsds) -> tuple[Sun | None, dict, str | None]:
    """The sun for reading heights from these buildings' shadows (one image): the ``given`` one
    (``engine.heights.sun.given_sun``), its azimuth solved from the crops where not given. Returns the Sun
    (None when no elevation is known or no azimuth can be solved), what the record says of it, and why
    the image cannot give heights (None when it can)."""
    facts = dict(given)
    if given["elevation_deg"] is None:
        return None, facts, ("heights from the image need the sun's elevation, which shadows alone cannot tell "
                             "from the height: give --sun-elevation or --sun-time")
    if given["azimuth_deg"] is None:
        try:
            fit = solve_sun_azimuth(crops, masks, gsds)
        except EngineError as error:
            return None, facts, str(error)
        facts.update(azimuth_deg=round(fit.azimuth_deg, 2), azimuth_from="image", azimuth_score=round(fit.score, 3),
                     azimuth_buildings=fit.buildings)
        if fit.score < MIN_AZIMUTH_SCORE:
            return None, facts, (f"no shadow direction agrees across the buildings (score {fit.score:.2f}, at least "
                                 f"{MIN_AZIMUTH_SCORE}): give --sun-azimuth")
    return Sun(float(facts["azimuth_deg"]), float(facts["elevation_deg"])), facts, None


def reading_window(bounds_px, sun: Sun, gsd: float, margin_px: float, image_shape) -> tuple:
    """The window (col0, row0, col1, row1) of an image to read a building's shadow in: its pixel bounds
    (col0, row0, col1, row1) grown by ``margin_px`` on every side and, on the shadow's side, by the reach of
    the shadow of a ``TALLEST_READ_M`` building (at most ``MAX_REACH_PX``); clipped to the image."""
    reach = min(TALLEST_READ_M / math.tan(math.radians(sun.elevation_deg)) / gsd, MAX_REACH_PX)
    along = shadow_direction(sun.azimuth_deg) * reach
    col0, row0, col1, row1 = bounds_px
    height, width = image_shape[:2]
    return (max(int(math.floor(col0 - margin_px + min(along[0], 0.0))), 0),
            max(int(math.floor(row0 - margin_px + min(along[1], 0.0))), 0),
            min(int(math.ceil(col1 + margin_px + max(along[0], 0.0))), width),
            min(int(math.ceil(row1 + margin_px + max(along[1], 0.0))), height))
