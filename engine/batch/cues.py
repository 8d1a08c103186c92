"""What the block tells every building's heights, solved once in the main process: the sun (for the shadows)
and the view (for the roofs' lean), each from the user, the image's metadata, or the first footprints' own
shadows and leans; and, per building in its worker, the one call of ``engine.heights.reading``."""
from __future__ import annotations

from dataclasses import dataclass

from ..heights.reading import read_heights
from .plan import Footprints, others_mask, sample_crops, window_mask

SUN_SAMPLE = 16  # footprints whose shadows the sun's azimuth is solved from (the first ones in the image)
SUN_MARGIN_M = 15.0  # ground around each of them that the azimuth is solved on
VIEW_SAMPLE = 16  # footprints whose leans the view's azimuth and angle are solved from
VIEW_REACH_M = 8.0  # the longest lean looked for when solving the azimuth (a 20 m building at 22° off nadir)


@dataclass(frozen=True)
class BlockCues:
    """The block's sun (``engine.heights.shadows.Sun``, None: the image gives no heights), why not
    (``image_reason``), the view whose leans are read (``engine.heights.lean.View`` or None), and how each was
    found (the manifest's ``sun`` and ``view``)."""

    sun: object = None
    image_reason: str | None = None
    view: object = None
    sun_facts: dict | None = None
    view_facts: dict | None = None


def block_cues(photo, found, settings, footprints: Footprints | None = None) -> BlockCues:
    """The sun (:func:`batch_sun`) and, under it, the view (:func:`batch_view`) of a block."""
    sun, sun_facts, image_reason = batch_sun(photo, found, settings)
    view, view_facts = batch_view(photo, found, settings, sun, footprints)
    return BlockCues(sun, image_reason, view, sun_facts, view_facts)


def batch_sun(photo, found, settings) -> tuple:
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
    solving = given["elevation_deg"] is not None and given["azimuth_deg"] is None
    sample = sample_crops(photo, found, SUN_MARGIN_M, SUN_SAMPLE) if solving else []
    crops, masks = [item[3] for item in sample], [item[4] for item in sample]
    sun, facts, reason = image_sun(given, crops, masks, [photo.gsd] * len(crops))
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
    return read_heights(pixels.heights, gsd, eave=settings.eave_height, ridge=settings.ridge_height,
                        storeys=settings.storeys, attributes=plan.attributes, fields=settings.fields, sun=cues.sun,
                        view=cues.view, image_reason=cues.image_reason,
                        correction=correction if settings.height_correction == "learned" else None,
                        roofnet=roofnet, roof_fields=roof_fields, surface=plan.surface)
