"""Metric heights: which eave and ridge a building gets, and the cloud mapped onto them.

The model gives the building's *shape* in the training data's pixel heights
(walls 0 to ``engine.core.frame.EAVE_HEIGHT``, roof up to about
``engine.core.frame.RIDGE_HEIGHT`` source pixels, whatever the building's size or
the image's zoom: CONVENTIONS.md). The metres come from elsewhere, decided in
:func:`building_heights` alone, in this order:

1. the user: eave and ridge heights in metres, or a number of storeys;
2. a surface model (an nDSM, a DSM and DTM, a LiDAR cloud: ``engine.heights.surface``): the eave and top it
   shows inside the footprint, with their spread (a :class:`SurfaceReading`), when it covers the footprint;
   its ground altitude is the building's ``base_altitude`` whichever rule decides;
3. a footprint's attributes, as OpenStreetMap uses them: ``height`` (top of
   the roof), ``min_height`` (where the building part starts above the
   ground), ``roof:height``, ``building:levels`` and ``roof:shape`` (``flat``:
   no roof rise; the shape is kept for later stages) (field names
   configurable). Values are OSM's: metres with or without a unit ("12",
   "12.5 m"), or feet and inches ("40'", "40'6\""); a value that is none of
   these ("12;14", "3,5", "tall") is not used, and :attr:`Heights.notes` says why;
4. the image: the eave and top its cast shadow shows (``engine.heights.shadows.read_shadow``, a
   :class:`ImageReading`), with their uncertainty, when the caller read one and it says a shadow was seen; or
   the shadow and the roof's lean off its footprint together (``engine.heights.lean.combine_cues``);
5. the default: ``DEFAULT_STOREYS`` storeys of ``STOREY_HEIGHT`` metres, and a
   roof rising at ``DEFAULT_PITCH_DEGREES`` from the outline to the point
   farthest inside the footprint (the hip-roof prior's rule), capped at
   ``MAX_ROOF_RISE`` so that wide buildings do not get towering roofs.

:func:`metric_points` then maps a pixel-height cloud piecewise: heights up to
the eave level are scaled onto base..eave, heights from the eave level to the
cloud's top onto eave..ridge (so the roof keeps its form and its highest point
is the ridge), and x and y are multiplied by the ground sampling distance.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, replace

import cv2
import numpy as np

from ..errors import EngineError
from ..core.frame import EAVE_HEIGHT

STOREY_HEIGHT = 3.0  # metres per storey, floor to floor
DEFAULT_STOREYS = 2
DEFAULT_PITCH_DEGREES = 30.0
MAX_ROOF_RISE = 5.0  # metres: the default roof of a wide building (a hall, a block) stops rising here
# The default as a footprint reads it (footprint_default): a shed, a garage or an annex is one storey.
SHED_AREA = 30.0  # m²: smaller footprints (a single garage is about 18) are one storey
ANNEX_SHARE = 1.0 / 3.0  # a footprint touching a building over 3 times its area is its annex
ANNEX_STOREYS = 1

# OpenStreetMap's keys; batch's --height-field and friends rename them.
DEFAULT_FIELDS = {"height": "height", "min_height": "min_height", "roof_height": "roof:height",
                  "levels": "building:levels", "roof_shape": "roof:shape"}
PLAUSIBLE_HEIGHTS = (2.0, 300.0)  # metres: heights outside are kept but warned of (a unit mistake, a typo)
FOOT = 0.3048  # metres


@dataclass(frozen=True)
class Heights:
    """Metres above the ground: where the walls start (base), end (eave) and the roof's top (ridge); the roof's
    shape when the attributes name it (OSM's roof:shape), and why an attribute was not used (notes)."""

    eave: float
    ridge: float
    base: float = 0.0
    source: str = "default"  # which rule decided the eave and ridge: user, surface, attributes, image or default
    roof_shape: str | None = None
    notes: tuple = ()  # what was ignored or looks wrong (attributes that could not be used, implausible heights)
    eave_sigma: float | None = None  # metres, one standard deviation: the surface model's or the image's reading
    top_sigma: float | None = None
    # why the surface model (whoever decided after it) or the image (when the default decided) did not decide
    reason: str | None = None
    cues: str | None = None  # the image's cues that were read, where the image decided: shadow, lean or both
    base_altitude: float | None = None  # the ground's altitude under the building (a surface model's DTM), metres

    def as_dict(self) -> dict:
        return {"base_height": self.base, "eave_height": self.eave, "top_height": self.ridge,
                "height_source": self.source, "eave_sigma": self.eave_sigma, "top_sigma": self.top_sigma,
                "height_reason": self.reason, "height_cues": self.cues, "base_altitude": self.base_altitude}


@dataclass(frozen=True)
class SurfaceReading:
    """What a surface model says of a building (``engine.heights.surface``): its eave and top above the ground
    with their sigmas, the ground's altitude under it (None without a DTM), the share of its footprint the model
    covers, and why its heights are not used (None: they are; eave and top are None)."""

    eave: float | None
    top: float | None
    eave_sigma: float | None = None
    top_sigma: float | None = None
    base_altitude: float | None = None
    coverage: float = 1.0
    reason: str | None = None


@dataclass(frozen=True)
class ImageReading:
    """What the image says of a building's heights, from one cue (the shadow) or several together (the shadow,
    the roof's shading through the learned correction, the lean): what :func:`building_heights` takes as
    ``image``. ``reason`` is None when it was read; else why not (eave and top None). ``cues`` names what was
    read ("shadow", "shadow+shading+correction", "lean", "shadow+lean", ...). The shadow's own facts:
    ``rays`` read, ``top_cue`` ("shadow" where the shadow fixed the roof's slope, "prior" where it only bounded
    it) and ``slope_deg``; ``shading_pitch_deg``: the pitch the roof's shading showed the correction."""

    eave: float | None
    top: float | None
    eave_sigma: float | None = None
    top_sigma: float | None = None
    rays: int = 0
    reason: str | None = None
    top_cue: str | None = None
    slope_deg: float | None = None
    cues: str | None = None
    shading_pitch_deg: float | None = None

    @property
    def corrected(self) -> bool:
        """Whether the learned correction (engine.heights.correction) moved the eave and top."""
        return "correction" in (self.cues or "")


@dataclass(frozen=True)
class Fallback:
    """What a building gets where neither the user, a surface model, its attributes nor the image decide, in
    place of the fixed default: the heights its block's known buildings suggest (``source`` "neighbours":
    ``engine.heights.neighbours``) or the default as its footprint reads (``source`` "default"), with their
    sigmas and why (``reason``)."""

    eave: float
    top: float
    source: str = "default"
    eave_sigma: float | None = None
    top_sigma: float | None = None
    reason: str | None = None


def roof_half_span(mask: np.ndarray, gsd: float) -> float:
    """Metres from the outline to the point farthest inside the footprint (half a gable's span)."""
    distance = cv2.distanceTransform(np.pad(mask.astype(np.uint8), 1), cv2.DIST_L2, 5)
    return float(distance.max()) * gsd


def default_roof_rise(half_span: float) -> float:
    return min(math.tan(math.radians(DEFAULT_PITCH_DEGREES)) * half_span, MAX_ROOF_RISE)


def footprint_default(half_span: float, area: float, attached_area: float | None = None) -> Fallback | None:
    """The default as the footprint reads it, where it is not the two storeys' (None: it is): a footprint under
    ``SHED_AREA`` m² (a shed, a garage) or an annex (``attached_area``: the largest building it touches) with
    under ``ANNEX_SHARE`` of that one's area is ``ANNEX_STOREYS`` storey, its roof the default's."""
    if area < SHED_AREA:
        why = f"a footprint of {area:.0f} m² (under {SHED_AREA:g}): one storey"
    elif attached_area is not None and area < ANNEX_SHARE * attached_area:
        why = (f"an annex of {area:.0f} m² attached to a {attached_area:.0f} m² building (under "
               f"{ANNEX_SHARE:.0%} of it): one storey")
    else:
        return None
    eave = ANNEX_STOREYS * STOREY_HEIGHT
    return Fallback(eave, eave + default_roof_rise(half_span), "default", reason=why)


def attribute_number(value) -> float | None:
    """An OSM-style length in metres ("12", "12.5", "12 m", 7, feet and inches "40'" or "40'6\""); None when
    absent or unreadable (:func:`attribute_problem` says why)."""
    if value is None or isinstance(value, bool):
        return None
    if isinstance(value, (int, float)):
        return float(value) if math.isfinite(value) else None
    text = str(value).strip()
    metres = re.fullmatch(r"([0-9]+(?:\.[0-9]+)?)\s*(m|metres|meters)?", text)
    if metres:
        return float(metres.group(1))
    feet = re.fullmatch(r"([0-9]+)'(?:\s*([0-9]+(?:\.[0-9]+)?)\")?", text)
    if feet:
        return (int(feet.group(1)) + float(feet.group(2) or 0) / 12.0) * FOOT
    return None


def attribute_problem(name: str, value) -> str | None:
    """Why a present attribute is not a length :func:`attribute_number` reads (None when it is, or is absent)."""
    absent = value is None or (isinstance(value, float) and math.isnan(value)) or not str(value).strip()
    if absent or attribute_number(value) is not None:  # NaN: a GeoPackage's or Shapefile's empty number
        return None
    text = str(value).strip()
    if ";" in text:
        why = "several values (OSM's ';'): give one"
    elif re.fullmatch(r"[0-9]+,[0-9]+", text):
        why = "a decimal comma: write it with a point"
    else:
        why = "not metres (\"12\", \"12.5 m\") nor feet and inches (\"40'6\\\"\")"
    return f"{name}={text!r} not used: {why}"


def check_positive(values) -> None:
    """EngineError for the first (name, value) given that is not a positive finite number (None: not given)."""
    for name, value in values:
        if value is not None and not (math.isfinite(value) and value > 0):
            raise EngineError(f"{name} must be a positive number of metres (storeys: a count), not {value}")


def check_top_not_below_eave(top: float | None, eave: float | None, name: str = "ridge") -> None:
    if top is not None and eave is not None and top < eave:
        raise EngineError(f"{name} height {top} m is below the eave height {eave} m: give {name} >= eave")


def check_eave_above_base(eave: float, base: float) -> None:
    if not eave > base:
        raise EngineError(f"the eave ({eave:g} m) must be above where the building starts ({base:g} m)")


def building_heights(half_span: float, eave: float | None = None, ridge: float | None = None,
                     storeys: float | None = None, attributes: dict | None = None,
                     fields: dict | None = None, image=None, image_reason: str | None = None,
                     surface: SurfaceReading | None = None, fallback: Fallback | None = None) -> Heights:
    """The one rule for a building's heights in metres (module docstring); ``half_span`` from
    :func:`roof_half_span`. User values (eave, ridge, storeys) win over the surface model (``surface``: a
    :class:`SurfaceReading`), which wins over attributes, which win over the image (``image``: an
    :class:`ImageReading`), which wins over the default; an attribute that cannot be used is ignored, and
    ``notes`` says why (with implausible heights). Where the surface model was given and did not decide, or the
    image was consulted (or, with ``image_reason``, could not be) and the default decided, ``reason`` says why.
    ``fallback`` (a :class:`Fallback`) takes the fixed default's place where the default would decide."""
    decided = rule_heights(half_span, eave, ridge, storeys, attributes, fields, image, image_reason, surface,
                           fallback)
    if surface is None:
        return decided
    why = f"surface model: {surface.reason or f'its eave {surface.eave:.1f} m is not above the base'}"
    reason = decided.reason if decided.source == "surface" else "; ".join(filter(None, (why, decided.reason)))
    return replace(decided, base_altitude=surface.base_altitude, reason=None if decided.source == "user" else reason)


def rule_heights(half_span, eave, ridge, storeys, attributes, fields, image, image_reason, surface,
                 fallback=None) -> Heights:
    """:func:`building_heights` but the surface model's reason and ground altitude."""
    check_positive((("eave height", eave), ("ridge height", ridge), ("storeys", storeys)))
    check_top_not_below_eave(ridge, eave)
    names = {**DEFAULT_FIELDS, **(fields or {})}
    given = {key: (attributes or {}).get(name) for key, name in names.items() if key != "roof_shape"}
    found = {key: attribute_number(value) for key, value in given.items()}
    notes = list(filter(None, (attribute_problem(names[key], value) for key, value in given.items())))
    for key in ("height", "levels", "roof_height", "min_height"):
        if found[key] is not None and not (found[key] > 0 or key == "min_height" and found[key] == 0):
            notes.append(f"attribute {names[key]}={given[key]!r} is not positive: ignored")
            found[key] = None
    shape = (attributes or {}).get(names["roof_shape"])
    roof_shape = (str(shape).strip().lower() if shape is not None else "") or None
    base = found["min_height"] or 0.0
    rise = 0.0 if roof_shape == "flat" else default_roof_rise(half_span)
    used = []  # the attributes that decided the eave or ridge
    user = eave is not None or ridge is not None or storeys is not None

    if storeys is not None and eave is None:
        eave = base + storeys * STOREY_HEIGHT
    if not user and surface is not None and surface.reason is None and surface.eave > base:
        top = surface.eave if roof_shape == "flat" else max(surface.top, surface.eave)
        heights = Heights(eave=float(surface.eave), ridge=float(top), base=float(base), source="surface",
                          roof_shape=roof_shape, eave_sigma=surface.eave_sigma, top_sigma=surface.top_sigma)
        return replace(heights, notes=tuple(notes + implausible_heights(heights)))
    if eave is None and ridge is None:
        top, roof, levels = found["height"], found["roof_height"], found["levels"]
        if top is not None and top <= base:
            notes.append(f"attribute {names['height']}={given['height']!r} is not above {names['min_height']}="
                         f"{given['min_height']!r}: the height is ignored, the building starts {base:g} m up")
            top = None
        if top is not None:
            fits = roof is not None and roof <= top - base
            if roof is not None and not fits:
                notes.append(f"attribute {names['roof_height']}={given['roof_height']!r} is more than the building's "
                             f"height above its base: ignored")
            used += ["height", "roof_height"] if fits else ["height"]
            roof = roof if fits else min(rise, (top - base) / 2.0)
            eave, ridge = top - roof, top
        elif levels is not None:
            used += ["levels", "roof_height"] if roof is not None else ["levels"]
            eave = base + levels * STOREY_HEIGHT
            ridge = eave + (roof if roof is not None else rise)
        elif image is not None and image.reason is None and roof is None and image.eave > base:
            top = image.eave if roof_shape == "flat" else max(image.top, image.eave)
            heights = Heights(eave=float(image.eave), ridge=float(top), base=float(base),
                              source="image", roof_shape=roof_shape, eave_sigma=image.eave_sigma,
                              top_sigma=image.top_sigma, cues=image.cues)
            return replace(heights, notes=tuple(notes + implausible_heights(heights)))
        else:
            used += ["roof_height"] if roof is not None else []
            if image is not None or image_reason:
                image_reason = image_reason or (image.reason if image.reason else
                                                f"the shadow's eave {image.eave:.1f} m is not above the base")
            if fallback is not None and fallback.eave > base:  # heights above the ground, as the known ones
                top = max(fallback.top, fallback.eave) if roof is None else fallback.eave + roof
                top = fallback.eave if roof_shape == "flat" else top
                heights = Heights(eave=float(fallback.eave), ridge=float(top), base=float(base),
                                  source=fallback.source, roof_shape=roof_shape, eave_sigma=fallback.eave_sigma,
                                  top_sigma=fallback.top_sigma,
                                  reason="; ".join(filter(None, (image_reason, fallback.reason))) or None)
                return replace(heights, notes=tuple(notes + implausible_heights(heights)))
            eave = base + DEFAULT_STOREYS * STOREY_HEIGHT
            ridge = eave + (roof if roof is not None else rise)
    elif ridge is None:
        ridge = eave + rise
    elif eave is None:
        eave = max(ridge - rise, base + (ridge - base) / 2.0)
    check_eave_above_base(eave, base)
    source = "user" if user else "attributes" if used else "default"
    heights = Heights(eave=float(eave), ridge=float(max(ridge, eave)), base=float(base), source=source,
                      roof_shape=roof_shape, reason=image_reason if source == "default" else None)
    return replace(heights, notes=tuple(notes + implausible_heights(heights)))


def implausible_heights(heights: Heights) -> list[str]:
    """Warnings for walls or a top outside PLAUSIBLE_HEIGHTS (used all the same)."""
    low, high = PLAUSIBLE_HEIGHTS
    return [f"{name} {value:g} m is outside the plausible {low:g}..{high:g} m"
            for name, value in (("wall height", heights.eave - heights.base), ("top height", heights.ridge))
            if not low <= value <= high]


def metric_z(z: np.ndarray, heights: Heights, top_level: float, eave_level: float = EAVE_HEIGHT) -> np.ndarray:
    """Model heights (source pixels) in metres: walls from 0 to the eave level, roof from there to ``top_level``."""
    z = np.asarray(z, dtype=np.float64)
    top_level = max(float(top_level), eave_level + 1e-6)
    wall = heights.base + z / eave_level * (heights.eave - heights.base)
    roof = heights.eave + (z - eave_level) / (top_level - eave_level) * (heights.ridge - heights.eave)
    return np.where(z <= eave_level, wall, roof)


def roof_metres(roof: np.ndarray, heights: Heights, cloud_top: float) -> np.ndarray:
    """A roof raster of model heights (source pixels, 0 off the roof) in metres, on the cloud's mapping but
    with the top level the higher of the cloud's top and the raster's: the refinement's cloud may stop below
    the field's peak, and the solid built from the raster must not rise above the building's top."""
    roof = np.asarray(roof, dtype=np.float64)
    top_level = max(float(cloud_top), float(roof.max()) if roof.size else 0.0)
    return np.where(roof > 0, metric_z(roof, heights, top_level), 0.0).astype(np.float32)


def model_z(z: np.ndarray, heights: Heights, top_level: float, eave_level: float = EAVE_HEIGHT) -> np.ndarray:
    """The inverse of :func:`metric_z`: heights on ``heights`` as model heights, the walls from 0 to
    ``eave_level`` and the roof from there to ``top_level``. A roof with no rise stays at the eaves."""
    z = np.asarray(z, dtype=np.float64)
    wall = (z - heights.base) / max(heights.eave - heights.base, 1e-6) * eave_level
    rise = heights.ridge - heights.eave
    roof = eave_level + (z - heights.eave) / rise * (top_level - eave_level) if rise > 0 else np.full_like(z, eave_level)
    return np.where(z <= heights.eave, wall, roof)


def edited_heights(old: Heights, eave: float, top: float) -> Heights:
    """The user's eave and top (metres) for a reconstructed building with ``old`` heights: same base, source
    "user". A roof with no rise stays flat, so its top is its eave. EngineError for heights out of order."""
    check_positive((("eave height", eave), ("top height", top)))
    check_eave_above_base(eave, old.base)
    check_top_not_below_eave(top, eave, "top")
    top = eave if old.ridge <= old.eave else top
    return replace(old, eave=float(eave), ridge=float(top), source="user", eave_sigma=None, top_sigma=None,
                   reason=None, notes=(), cues=None)


def rescaled_z(z: np.ndarray, old: Heights, new: Heights, on_roof: np.ndarray | None = None) -> np.ndarray:
    """Heights in metres on ``old`` moved onto ``new``: the walls stretched from the base to the new eave,
    the roof from the eave to the new top, each affine in z, so a planar face stays planar. ``on_roof``
    marks the points of roof faces, moved as roof wherever they lie (a roof face's edge may dip below the
    eave); without it, what is above the old eave is roof."""
    z = np.asarray(z, dtype=np.float64)
    wall = new.base + (z - old.base) * (new.eave - new.base) / max(old.eave - old.base, 1e-6)
    rise = old.ridge - old.eave
    roof = new.eave + (z - old.eave) * ((new.ridge - new.eave) / rise if rise > 0 else 0.0)
    return np.where(z > old.eave if on_roof is None else on_roof, roof, wall)


def metric_points(points: np.ndarray, gsd: float, heights: Heights, eave_level: float = EAVE_HEIGHT) -> np.ndarray:
    """A cloud in source pixels (x = column, y = -row, z = model height) in metres on ``heights``."""
    points = np.asarray(points, dtype=np.float64)
    out = np.empty_like(points)
    out[:, :2] = points[:, :2] * gsd
    out[:, 2] = metric_z(points[:, 2], heights, float(points[:, 2].max()), eave_level)
    return out


def metric_reconstruction(result, gsd: float, heights: Heights):
    """A pixel-unit ``engine.pipeline.Reconstruction`` at true size (x, y times the GSD, z on ``heights``)."""
    if result.units_per_pixel != 1.0:
        raise ValueError("metric_reconstruction takes a reconstruction in source pixels (gsd=None)")
    points = metric_points(result.points, gsd, heights)
    centroid = np.asarray(result.centroid, dtype=np.float64) * gsd  # the camera's frame: x and y are what count
    roof = getattr(result, "roof_heights", None)
    if roof is not None:
        roof = roof_metres(roof, heights, float(result.points[:, 2].max()))
    return replace(result, points=points.astype(np.float32), centroid=centroid, radius=result.radius * gsd,
                   units_per_pixel=float(gsd), roof_heights=roof,
                   settings={**result.settings, "gsd": gsd, **heights.as_dict()})


PIXEL_UNITS_NOTE = (f"units: source pixels; no ground sampling distance was given, so heights are the training "
                    f"data's (walls {EAVE_HEIGHT:g} px, roof tops about 145 px), not metres")
