"""What the block tells every building's heights, solved once in the main process: the sun (for the shadows)
and the view (for the roofs' lean), each from the user, the image's metadata, or the first footprints' own
shadows and leans; and, per building in its worker, the one call of ``engine.heights.reading``."""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..heights.reading import read_heights
from .plan import Footprints, others_mask, sample_crops, window_mask

SUN_SAMPLE = 16  # footprints whose shadows the sun's azimuth is solved from (the first ones in the image)
SUN_MARGIN_M = 15.0  # ground around each of them that the azimuth is solved on
VIEW_SAMPLE = 16  # footprints whose leans the view's azimuth and angle are solved from
VIEW_REACH_M = 8.0  # the longest lean looked for when solving the azimuth (a 20 m building at 22° off nadir)


@dataclass(frozen=True)
class BlockCues:
    """The block's sun (``engine.heights.shadows.Sun``, None: the image gives no heights), why not
    (``image_reason``), the view whose leans are read (``engine.heights.lean.View`` or None), how each was
    found (the manifest's ``sun`` and ``view``), and what the block knows (:func:`block_knowledge`): the
    buildings' known heights by id and the unknown ones' fallbacks."""

    sun: object = None
    image_reason: str | None = None
    view: object = None
    sun_facts: dict | None = None
    view_facts: dict | None = None
    known: dict = field(default_factory=dict)  # building id -> (eave, top): the --known-heights file's, the user's
    fallbacks: dict = field(default_factory=dict)  # building id -> engine.heights.rule.Fallback, not the default


def block_cues(photo, found, settings, footprints: Footprints | None = None) -> BlockCues:
    """The sun (:func:`batch_sun`) and, under it, the view (:func:`batch_view`) of a block."""
    sun, sun_facts, image_reason = batch_sun(photo, found, settings, footprints)
    view, view_facts = batch_view(photo, found, settings, sun, footprints)
    return BlockCues(sun, image_reason, view, sun_facts, view_facts)


def batch_sun(photo, found, settings, footprints: Footprints | None = None) -> tuple:
    """The sun for the image's heights and the rule's record: (Sun or None, the manifest's ``sun``, why
    the image gives no heights or None). The elevation from the user, the time or the image's metadata
    (``engine.heights.sun.given_sun``); the azimuth too, or solved from the shadows of the first footprints in the
    image (``engine.heights.shadows.image_sun``)."""
    from ..heights.shadows import image_sun
    from ..heights.sun import given_sun

    if settings.heights == "default":
        return None, {"heights": "default", "why": "--heights default"}, None
    left, bottom, right, top = photo.bounds
    given = given_sun(settings, photo.crs, ((left + right) / 2.0, (bottom + top) / 2.0), photo.metadata)
    if given["azimuth_deg"] is None and given["elevation_deg"] is None:  # a surface model's shadows may tell it
        from ..heights.surface_sun import given_surface_sun

        polygons = list((footprints or Footprints(found)).polygons.values())
        given = given_surface_sun(given, photo, settings, polygons)
    if given.get("date") is not None and given["elevation_deg"] is None:  # the date's elevation needs the azimuth
        given = solved_azimuth(given, photo, found)
    solving = given["elevation_deg"] is not None and given["azimuth_deg"] is None
    sample = sample_crops(photo, found, SUN_MARGIN_M, SUN_SAMPLE) if solving else []
    crops, masks = [item[3] for item in sample], [item[4] for item in sample]
    sun, facts, reason = image_sun(given, crops, masks, [photo.gsd] * len(crops))
    reason = given.get("azimuth_why") or given.get("surface_sun_why") or reason
    return sun, {"heights": "image" if sun else "default", **facts, **({"why": reason} if reason else {})}, reason


def sample_shadow(polygon, index: int, bounds_px, photo, sun, footprints: Footprints | None, lean_m=None):
    """What one footprint's shadow says, uncorrected, read in its window with the other footprints there."""
    from ..heights.shadows import read_shadow, reading_window

    around = reading_window(bounds_px, sun, photo.gsd, 0.0, photo.rgb.shape)
    col0, row0, col1, row1 = around
    others = others_mask(footprints.around(index, photo, around), photo, around) if footprints else None
    return read_shadow(photo.rgb[row0:row1, col0:col1], window_mask(polygon, photo, around), photo.gsd, sun, others,
                       lean_m)


def batch_view(photo, found, settings, sun, footprints: Footprints | None) -> tuple:
    """The view for reading heights from the roofs' lean, and the manifest's ``view``: (View or None, facts).
    Its azimuth and off-nadir angle from the user or the image's metadata (``engine.heights.lean.given_view``);
    the azimuth else solved from the first footprints' leans, the angle from their leans against their
    shadows' eaves. Read only where the image gives heights (``sun``: the shadows are the lean's scale)."""
    from ..heights.lean import View, given_view, read_lean, solve_off_nadir, solve_view_azimuth

    if sun is None:
        return None, {"why": "no heights are read from the image"}
    facts = given_view(settings, photo.metadata)
    sample = []
    if facts["azimuth_deg"] is None or facts["off_nadir_deg"] is None:
        sample = sample_crops(photo, found, VIEW_REACH_M + 2.0, VIEW_SAMPLE)
    if facts["azimuth_deg"] is None:
        fit = solve_view_azimuth([item[3] for item in sample], [item[4] for item in sample],
                                 [photo.gsd] * len(sample), VIEW_REACH_M)
        facts.update(azimuth_evidence=round(fit.evidence, 3), azimuth_buildings=fit.buildings)
        if fit.azimuth_deg is None:
            return None, {**facts, "why": fit.reason}
        facts.update(azimuth_deg=round(fit.azimuth_deg, 2), azimuth_from="image")
    if facts["off_nadir_deg"] is None:
        view = View(float(facts["azimuth_deg"]))
        leans = [read_lean(crop, mask, photo.gsd, view) for _, _, _, crop, mask in sample]
        shadows = [sample_shadow(polygon, index, bounds, photo, sun, footprints, lean.offset_m)
                   for (index, polygon, bounds, _, _), lean in zip(sample, leans)]
        angle, why = solve_off_nadir(leans, [s.eave if s.reason is None else None for s in shadows])
        if angle is None:
            return None, {**facts, "why": why}
        facts.update(off_nadir_deg=round(angle, 2), off_nadir_from="image",
                     off_nadir_buildings=sum(s.reason is None and lean.offset_m is not None
                                             for s, lean in zip(shadows, leans)))
    return View(float(facts["azimuth_deg"]), float(facts["off_nadir_deg"])), facts


def building_heights_read(plan, pixels, gsd: float, settings, cues: BlockCues | None, correction=None,
                          roofnet=None, roof_fields=None):
    """A planned building's heights (``engine.heights.reading.read_heights``) from its cut ``pixels`` and the
    block's ``cues``; ``correction``, ``roofnet``, ``roof_fields``: the worker's learned correction, roof
    network and the network's reading of this building; the surface model's reading is the plan's."""
    cues = cues or BlockCues()
    eave, ridge = cues.known.get(plan.id, (settings.eave_height, settings.ridge_height))
    return read_heights(pixels.heights, gsd, eave=eave, ridge=ridge,
                        storeys=settings.storeys if plan.id not in cues.known else None, attributes=plan.attributes,
                        fields=settings.fields, sun=cues.sun, view=cues.view, image_reason=cues.image_reason,
                        correction=correction if settings.height_correction == "learned" else None,
                        roofnet=roofnet, roof_fields=roof_fields, surface=plan.surface,
                        fallback=cues.fallbacks.get(plan.id))


def solved_azimuth(given: dict, photo, found) -> dict:
    """``given`` with the azimuth solved from the first footprints' shadows where it is not given, and the
    elevation then from the date (``engine.heights.calibrate.solved_azimuth``)."""
    from ..heights.calibrate import solved_azimuth as solved

    sample = sample_crops(photo, found, SUN_MARGIN_M, SUN_SAMPLE) if given["azimuth_deg"] is None else []
    return solved(given, [item[3] for item in sample], [item[4] for item in sample], [photo.gsd] * len(sample))


CALIBRATED_FROM = ("date", None)  # an elevation from these is calibrated by known buildings where there are any


def block_knowledge(cues: BlockCues, plans, photo, found, settings, known_file: dict,
                    footprints: Footprints | None) -> BlockCues:
    """``cues`` with what the block's known buildings tell (``known_file``: ``--known-heights``' id -> (eave,
    top); the others known from the user, their attributes or the surface model, by the rule): the sun's
    elevation calibrated by their shadows (``engine.heights.calibrate``) where neither the user, the time nor
    the metadata gave it, the view solved again under a new sun, and each unknown building's fallback: its
    known neighbours' (``engine.heights.neighbours``), else the default as its footprint reads it."""
    from shapely import STRtree

    from ..heights.neighbours import KnownBuilding, neighbour_heights
    from ..heights.rule import (DEFAULT_STOREYS, STOREY_HEIGHT, Fallback, building_heights, default_roof_rise,
                                footprint_default, roof_half_span)
    from ..geo.footprints import clean_polygon
    from .plan import EDGE_SHARE, crop_mask

    known, unknown = [], []
    spans, areas = {}, {}
    for plan in plans:
        spans[plan.id] = roof_half_span(crop_mask(plan.polygon, photo, plan.crop), photo.gsd)
        # a footprint the image's edge cuts does not tell the building's size: None
        whole = clean_polygon(found[plan.index].geometry)[0]
        areas[plan.id] = plan.polygon.area if plan.polygon.area >= EDGE_SHARE * whole.area else None
        eave, ridge = known_file.get(plan.id, (settings.eave_height, settings.ridge_height))
        storeys = settings.storeys if plan.id not in known_file else None
        decided = building_heights(spans[plan.id], eave, ridge, storeys, plan.attributes, settings.fields,
                                   surface=plan.surface)
        if decided.source in ("user", "surface", "attributes"):
            # the eave itself known (not the rule's from a top): what its shadow is compared with
            eave_known = decided.source == "surface" or eave is not None or storeys is not None
            known.append((plan, decided, eave_known))
        else:
            unknown.append(plan)
    cues = replace(cues, known={plan.id: known_file[plan.id] for plan in plans if plan.id in known_file})
    if not unknown:
        return cues
    polygons = [plan.polygon for plan in plans]
    tree = STRtree(polygons)
    known_buildings = [KnownBuilding(plan.id, plan.centroid, areas[plan.id], heights.eave, heights.ridge)
                       for plan, heights, _ in known]

    def fallback(plan, among):
        """The plan's fallback from the known buildings ``among``; None where the fixed default is it."""
        touching = [polygons[int(at)] for at in tree.query(plan.polygon.buffer(ATTACHED_M))
                    if polygons[int(at)] is not plan.polygon]
        largest = max((polygon.area for polygon in touching), default=None)
        area, span = areas[plan.id], spans[plan.id]
        fixed = DEFAULT_STOREYS * STOREY_HEIGHT
        storeys = Fallback(fixed, fixed + default_roof_rise(span))
        if area is None:
            default = replace(storeys, reason="cut by the image's edge, its footprint does not tell its size: two "
                                              "storeys")
        else:
            default = footprint_default(span, area, largest)
        return neighbour_heights(plan.centroid, area, among, default or storeys) or default

    if known and settings.heights != "default" and (cues.sun_facts or {}).get("elevation_from") in CALIBRATED_FROM:
        # what each known building would get from the others, were it unknown: what the image must beat
        left_out = []
        for plan, _, _ in known:
            found_for = fallback(plan, [other for other in known_buildings if other.id != plan.id])
            fixed = building_heights(spans[plan.id])
            left_out.append((found_for.eave, found_for.top) if found_for else (fixed.eave, fixed.ridge))
        cues = calibrated_sun(cues, *zip(*known), left_out, photo, found, settings, footprints)
    fallbacks = {plan.id: found for plan in unknown if (found := fallback(plan, known_buildings)) is not None}
    return replace(cues, fallbacks=fallbacks)


ATTACHED_M = 0.5  # footprints this near touch (a shared wall drawn twice)


def calibrated_sun(cues: BlockCues, plans, heights, eaves_known, fallbacks, photo, found, settings,
                   footprints) -> BlockCues:
    """``cues`` with the sun's elevation from the known buildings (``plans`` with their ``heights``; each one's
    eave is compared where ``eaves_known`` says it was given or measured, else its top; ``fallbacks``: the
    (eave, top) each would get from the others) where their shadows agree on one and read them better than the others
    do (``engine.heights.calibrate.calibrate_elevation``; the azimuth the given or the shadows' own), the view
    solved under it; else as they were, the record saying why."""
    from ..heights.calibrate import ELEVATIONS_DEG, MOST_CALIBRATING, calibrate_elevation
    from ..heights.shadows import Sun, reading_window

    given = {key: value for key, value in (cues.sun_facts or {}).items() if key not in ("heights", "why")}
    if given.get("azimuth_deg") is None:
        given = solved_azimuth({**given, "elevation_deg": None}, photo, found)
        if given["azimuth_deg"] is None:
            return replace(cues, sun_facts={**cues.sun_facts, "calibration": given["azimuth_why"]},
                           image_reason=given["azimuth_why"])
    lowest = Sun(float(given["azimuth_deg"]), float(ELEVATIONS_DEG[0]))  # the longest shadow read
    buildings = []
    for plan, decided, measured_eave, fallback in list(zip(plans, heights, eaves_known,
                                                           fallbacks))[:MOST_CALIBRATING]:
        pixels = photo.to_pixels(np.asarray(plan.polygon.exterior.coords)[:, :2])
        low, high = pixels.min(axis=0), pixels.max(axis=0)
        around = reading_window((low[0], low[1], high[0], high[1]), lowest, photo.gsd, 0.0, photo.rgb.shape)
        col0, row0, col1, row1 = around
        others = others_mask(footprints.around(plan.index, photo, around), photo, around) if footprints else None
        buildings.append((photo.rgb[row0:row1, col0:col1], window_mask(plan.polygon, photo, around), others,
                          photo.gsd, decided.eave if measured_eave else None, decided.ridge, fallback))
    elevation, facts = calibrate_elevation(float(given["azimuth_deg"]), buildings)
    if elevation is None:
        why = facts.pop("why")
        return replace(cues, sun_facts={**cues.sun_facts, **facts, "calibration": why},
                       image_reason=cues.image_reason if cues.sun is not None else why)
    sun = Sun(float(given["azimuth_deg"]), elevation)
    sun_facts = {**given, **facts, "heights": "image", "elevation_deg": round(elevation, 2),
                 "elevation_from": f"{facts['calibrating_buildings']} known buildings"}
    view, view_facts = batch_view(photo, found, settings, sun, footprints)
    return replace(cues, sun=sun, image_reason=None, view=view, sun_facts=sun_facts, view_facts=view_facts)
