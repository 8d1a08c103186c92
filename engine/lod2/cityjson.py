"""CityJSON 2.0 of building solids: LoD2 Solids with semantic surfaces, for the urban-modelling tools.

Each building is a ``Building`` city object with one ``Solid`` geometry (lod
"2.2": planar roof faces, no overhangs). Its shell lists every planar face as
a polygon (outer ring counter-clockwise seen from outside, then holes), and
``semantics`` names each face GroundSurface, WallSurface or RoofSurface.
Vertices are integers under ``transform`` (CityJSON's compression), at
``precision`` output units.

CityJSON expects a projected reference system in metres: reconstruct with a
ground sampling distance for true sizes; without one the coordinates are
source pixels, said so in each building's ``aim2pc_units`` attribute.
"""
from __future__ import annotations

import json

import numpy as np

from ..errors import EngineError
from ..core.files import atomic_path
from .solid import BuildingSolid, GROUND, ROOF, WALL

SEMANTIC_TYPES = {GROUND: "GroundSurface", WALL: "WallSurface", ROOF: "RoofSurface"}
LOD = "2.2"


def city_json(solids: dict, units: str = "metres", precision: float = 0.001, reference_system: str | None = None,
              offset=(0.0, 0.0, 0.0)) -> dict:
    """The CityJSON document of solids (name -> BuildingSolid), moved by ``offset`` (say, a tile's corner)."""
    if not solids:
        raise EngineError("no building solids to write as CityJSON")
    if not precision > 0:
        raise EngineError(f"CityJSON precision must be a positive length, not {precision}")
    everything = np.concatenate([solid.vertices for solid in solids.values()]) + np.asarray(offset, dtype=np.float64)
    translate = everything.min(axis=0)
    objects, vertices, base = {}, [], 0
    kinds = sorted(SEMANTIC_TYPES)
    for name, solid in solids.items():
        if not isinstance(solid, BuildingSolid):
            raise EngineError(f"{name!r} is not a building solid")
        shell = [[[int(v) + base for v in ring] for ring in surface.rings] for surface in solid.surfaces]
        values = [kinds.index(surface.kind) for surface in solid.surfaces]
        objects[str(name)] = {
            "type": "Building",
            "attributes": {"aim2pc_units": units, "aim2pc_flat_fallback": bool(solid.flat_fallback),
                           "aim2pc_roof_planes": int(len(solid.planes))},
            "geometry": [{"type": "Solid", "lod": LOD, "boundaries": [shell],
                          "semantics": {"surfaces": [{"type": SEMANTIC_TYPES[k]} for k in kinds],
                                        "values": [values]}}],
        }
        vertices.append(solid.vertices + np.asarray(offset, dtype=np.float64))
        base += len(solid.vertices)
    quantised = np.round((np.concatenate(vertices) - translate) / precision).astype(np.int64)
    extent = [*(everything.min(axis=0)).tolist(), *(everything.max(axis=0)).tolist()]
    metadata = {"geographicalExtent": extent, "title": "AIM2PC building reconstructions"}
    if reference_system:
        metadata["referenceSystem"] = reference_system
    return {"type": "CityJSON", "version": "2.0",
            "transform": {"scale": [precision] * 3, "translate": translate.tolist()},
            "metadata": metadata, "CityObjects": objects, "vertices": quantised.tolist()}


def write_cityjson(solids: dict, path, **options):
    """Write :func:`city_json` of the solids to ``path`` (atomically); returns the document."""
    document = city_json(solids, **options)
    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(document, separators=(",", ":")))
    return document
