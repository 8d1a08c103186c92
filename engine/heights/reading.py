"""One call for a building's heights: what the caller knows in, ``Heights`` out.

``reconstruct`` (one image) and ``batch`` (a block's footprints) both call :func:`read_heights` with what
each knows: the pixels around the building (:class:`HeightWindow`), its footprint there, the GSD, the user's
values, the surface model's reading and the footprint's attributes, the sun, the view, the neighbours' footprints, the learned correction
and the roof network's reading made for the reconstruction. The rule (``engine.heights.rule``) decides; the
image is read only where the rule would consult it (neither the user, the surface model nor the attributes
decide).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rule import Heights, building_heights, footprint_default, roof_half_span


@dataclass(frozen=True)
class HeightWindow:
    """The pixels around one building, cut once: ``rgb`` (uint8 RGB), the footprint's ``mask`` there, the other
    footprints (``others``, None where unknown), and the parts of it each reader looks at, (col0, row0, col1,
    row1) in its pixels (None: all of it): the shadow's reach on its side, the lean's around the footprint."""

    rgb: np.ndarray
    mask: np.ndarray
    others: np.ndarray | None = None
    shadow_part: tuple | None = None
    lean_part: tuple | None = None

    def part(self, bounds: tuple | None) -> tuple:
        """(rgb, mask, others) of a part (views, no copy)."""
        if bounds is None:
            return self.rgb, self.mask, self.others
        col0, row0, col1, row1 = bounds
        cut = (slice(row0, row1), slice(col0, col1))
        return self.rgb[cut], self.mask[cut], None if self.others is None else self.others[cut]


def read_heights(window: HeightWindow, gsd: float, *, eave: float | None = None, ridge: float | None = None,
                 storeys: float | None = None, attributes: dict | None = None, fields: dict | None = None,
                 sun=None, view=None, image_reason: str | None = None, correction=None, roofnet=None,
                 roof_fields=None, surface=None, fallback=None) -> Heights:
    """The building's heights by the rule: the user's ``eave``/``ridge``/``storeys``, else the ``surface`` model's
    reading (an ``engine.heights.rule.SurfaceReading``, read by the caller), else its ``attributes``
    (``fields`` renames their keys), else the image (its shadow under ``sun``, an ``engine.heights.shadows.Sun``,
    read past the ``others``; off nadir, with ``view`` an ``engine.heights.lean.View`` whose angle is known, the
    roof's lean too; moved by ``correction``, an ``engine.heights.correction.HeightCorrection``, which reads the
    roof's shading from ``roof_fields`` or with ``roofnet``), else the default. ``image_reason``: why the image
    is not consulted (no sun), for the record; ``fallback`` (an ``engine.heights.rule.Fallback``: the known
    neighbours', the footprint's default) takes the fixed default's place. Bad user values or attributes raise
    EngineError."""
    half_span = roof_half_span(window.mask, gsd)
    fallback = fallback or footprint_default(half_span, float(window.mask.sum()) * gsd * gsd)
    decided = building_heights(half_span, eave, ridge, storeys, attributes, fields, None, image_reason, surface,
                               fallback)
    if sun is None or decided.source in ("user", "surface", "attributes"):
        return decided
    lean = None
    if view is not None:
        from .lean import read_lean

        lean_rgb, lean_mask, _ = window.part(window.lean_part)
        lean = read_lean(lean_rgb, lean_mask, gsd, view)
    from .shadows import read_shadow

    rgb, mask, others = window.part(window.shadow_part)
    lean_m = lean.offset_m if lean is not None else None
    reading = read_shadow(rgb, mask, gsd, sun, others, lean_m)
    if correction is not None:
        reading = correction.apply(reading, rgb, mask, gsd, sun, roofnet, lean_m, roof_fields)
    if lean is not None:
        from .lean import combine_cues, lean_eave

        reading = combine_cues(reading, lean_eave(lean, view), half_span)
    return building_heights(half_span, eave, ridge, storeys, attributes, fields, reading, image_reason, surface,
                            fallback)
