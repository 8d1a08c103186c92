"""An unknown building's heights from its block's known ones: what similar footprints nearby are.

Where some of a block's heights are known (the user's, ``--known-heights``, attributes, a surface model), an
unknown building's fallback is their weighted mean instead of the fixed default: each known building weighs
by how near it is (``exp(-distance / NEAR_M)``) and how alike in size (``exp(-|ln(area ratio)| /
SIZE_SCALE)``), and the default (as the footprint reads it: ``engine.heights.rule.footprint_default``) weighs
``PRIOR_WEIGHT``, so a block whose known buildings are far or unlike stays near it. The sigma is the weighted
spread of what was averaged, the reason names how many and the nearest. The record's ``height_source`` is
"neighbours".
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .rule import Fallback

NEAR_M = 50.0  # a known building this far weighs 1/e of one next door (a street's length: the same street)
SIZE_SCALE = 0.7  # a known building this many e-folds larger or smaller (about twice) weighs 1/e
PRIOR_WEIGHT = 0.25  # the default's weight against the known buildings' (one next door, alike: 1)
MIN_SIGMA_M = 0.5  # the spread of a few alike neighbours understates what this building may be


@dataclass(frozen=True)
class KnownBuilding:
    """A building whose heights are known: its id, centroid (x, y metres in the block's CRS), footprint area
    (m²; None where the image's edge cuts it, so that its size is unknown), eave and top (metres above the
    ground)."""

    id: str
    centroid: tuple
    area: float | None
    eave: float
    top: float


def neighbour_heights(centroid, area: float | None, known: list, default: Fallback) -> Fallback | None:
    """The fallback of a building at ``centroid`` with footprint ``area`` from the ``known`` buildings (a list of
    :class:`KnownBuilding`) and the ``default`` it would get without them; None without known buildings.
    Where either size is unknown (None), only nearness weighs."""
    if not known:
        return None
    where = np.array([building.centroid for building in known], dtype=float)
    distance = np.hypot(*(where - np.asarray(centroid, dtype=float)).T)
    size = np.array([0.0 if area is None or building.area is None else abs(math.log(max(area, 1.0) /
                                                                                   max(building.area, 1.0)))
                     for building in known])
    weight = np.exp(-distance / NEAR_M - size / SIZE_SCALE)
    weights = np.append(weight, PRIOR_WEIGHT)
    eaves = np.append([building.eave for building in known], default.eave)
    tops = np.append([building.top for building in known], default.top)
    share = weights / weights.sum()
    eave, top = float(share @ eaves), float(share @ tops)

    def sigma(values, mean):
        return max(math.sqrt(float(share @ (values - mean) ** 2)), MIN_SIGMA_M)

    nearest = int(np.argmax(weight))
    size_told = "" if known[nearest].area is None else f", {known[nearest].area:.0f} m²"
    reason = (f"from {len(known)} known buildings, weighted by nearness and size (the most alike: "
              f"{known[nearest].id}, {distance[nearest]:.0f} m away{size_told}), "
              f"{1.0 - share[-1]:.0%} of the weight against the default's")
    return Fallback(eave, max(top, eave), "neighbours", sigma(eaves, eave), sigma(tops, top), reason)
