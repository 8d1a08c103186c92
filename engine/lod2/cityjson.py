"""CityJSON 2.0 of building solids: LoD2 Solids with semantic surfaces, for the urban-modelling tools.

Each building is a ``Building`` city object with two ``Solid`` geometries: lod
"2.2" (planar roof faces, no overhangs), then lod "1.2", its block (Biljecki et
al.'s LoD 1.2, as CityJSON and the 3D BAG use the LoDs: a flat-topped prism on
the footprint): the LoD2 solid's ground face extruded from its base to its top
(the recorded top height), so the block holds the LoD2 solid. The 3D BAG's
LoD 1.2 stops at the roof's 70th height percentile instead. Its shell lists every planar face as
a polygon (outer ring counter-clockwise seen from outside, then holes), and
``semantics`` names each face GroundSurface, WallSurface or RoofSurface.
Vertices are integers under ``transform`` (CityJSON's compression), at
``precision`` output units.

Planarity: a face whose vertices (as written, after the rounding) lie more
than ``PLANARITY_TOLERANCE`` (1 cm) from their best-fitting plane, as a roof
rebuilt with one height per vertex can, is written as its triangles instead,
each its own surface of the face's kind. The triangles are those of the mesh,
so the shell stays closed; projecting the vertices onto the face's plane would
move them off the neighbouring faces that share them.

Georeference: ``offset`` moves the solids into the CRS (a batch's block
origin, an image's transform) and ``reference_system`` names it
(:func:`reference_system_url` of a pyproj-readable CRS). CityJSON expects a
projected reference system in metres: reconstruct with a ground sampling
distance for true sizes; without one the coordinates are source pixels, said
so in each building's ``aim2pc_units`` attribute. Heights are above the ground
(the ground face at z = 0 plus the building's base height), or altitudes where
the caller's ``offset`` adds the ground's altitude (a batch with a DTM: each
building's ``aim2pc_base_altitude``).

Attributes, as the 3D BAG gives them (under the ``aim2pc_`` prefix): units,
heights, their source, their sigmas and whether they are the default's
(``height_attributes``), the roof type
(``roof_type``), and the quality: the solid's warnings, whether it fell back
to a flat roof, its roof planes, how far its roof is from them and how many
faces were written triangulated (``aim2pc_off_plane``: the largest distance
of a face's vertices from their best plane, before that).
"""
from __future__ import annotations

import json

import numpy as np

from ..errors import EngineError
from ..core.files import atomic_path
from .solid import BuildingSolid, GROUND, ROOF, WALL

SEMANTIC_TYPES = {GROUND: "GroundSurface", WALL: "WallSurface", ROOF: "RoofSurface"}
LOD = "2.2"
BLOCK_LOD = "1.2"
PLANARITY_TOLERANCE = 0.01  # metres: what val3dity's planarity check allows by default
HORIZONTAL_SLOPE = 0.02  # a roof plane rising less than 2 cm a metre (about 1 degree) is flat


def reference_system_url(crs) -> str | None:
    """CityJSON's name of a CRS (WKT, "EPSG:32616", ...): ``https://www.opengis.net/def/crs/EPSG/0/32616``;
    None when there is none or it has no authority code."""
    if crs is None:
        return None
    from pyproj import CRS

    authority = CRS.from_user_input(crs).to_authority()
    return f"https://www.opengis.net/def/crs/{authority[0]}/0/{authority[1]}" if authority else None


def height_attributes(heights: dict) -> dict:
    """The attributes of a building's heights in metres (``Heights.as_dict()``, or a reconstruction's
    settings): base, eave and top height, the rule that gave them and whether it was the default (two storeys
    and the hip-roof prior's rise: no reading of this building), with the surface model's or the image's
    uncertainty where they gave them."""
    attributes = {"aim2pc_base_height": round(float(heights["base_height"]), 3),
                  "aim2pc_eave_height": round(float(heights["eave_height"]), 3),
                  "aim2pc_top_height": round(float(heights["top_height"]), 3),
                  "aim2pc_height_source": heights["height_source"],
                  "aim2pc_default_heights": heights["height_source"] == "default"}
    for key in ("eave_sigma", "top_sigma", "base_altitude"):
        if heights.get(key) is not None:
            attributes[f"aim2pc_{key}"] = round(float(heights[key]), 3)
    if heights.get("roof_source") is not None:  # what shaped the roof: the surface model's or the image's
        attributes["aim2pc_roof_source"] = heights["roof_source"]
    return attributes


def roof_type(solid: BuildingSolid) -> str:
    """The roof's type, in the 3D BAG's words: no planes (a flat fallback), horizontal, multiple horizontal or
    slanted."""
    if solid.flat_fallback or not len(solid.planes):
        return "no planes"
    if np.hypot(solid.planes[:, 0], solid.planes[:, 1]).max() >= HORIZONTAL_SLOPE:
        return "slanted"
    return "horizontal" if len(solid.planes) == 1 else "multiple horizontal"


def off_plane(points: np.ndarray) -> float:
    """The largest distance of the points from the plane that fits them best (0 for three points)."""
    centred = points - points.mean(axis=0)
    normal = np.linalg.svd(centred, full_matrices=False)[2][-1]
    return float(np.abs(centred @ normal).max())


def worst_off_plane(document: dict) -> float:
    """The largest distance of a polygon's vertices from its plane, over every polygon of a CityJSON
    document (its coordinates as written: the transform applied)."""
    vertices = np.asarray(document["vertices"], dtype=np.float64) * document["transform"]["scale"]
    worst = 0.0
    for city_object in document["CityObjects"].values():
        for geometry in city_object["geometry"]:
            for shell in geometry["boundaries"]:
                for surface in shell:
                    worst = max(worst, off_plane(vertices[np.concatenate(surface)]))
    return worst


def _shell(solid: BuildingSolid, written: np.ndarray, base: int):
    """The shell's surfaces (vertex index rings, offset by ``base``), each surface's kind, how many faces were
    split into their triangles for being off their plane, and the largest distance of a face from its plane."""
    surfaces, kinds, triangulated, worst = [], [], 0, 0.0
    for number, surface in enumerate(solid.surfaces):
        distance = off_plane(written[np.concatenate(surface.rings)])
        worst = max(worst, distance)
        if distance <= PLANARITY_TOLERANCE:
            surfaces.append([[int(v) + base for v in ring] for ring in surface.rings])
            kinds.append(surface.kind)
            continue
        triangulated += 1
        for triangle in solid.faces[solid.face_surfaces == number]:
            surfaces.append([[int(v) + base for v in triangle]])
            kinds.append(surface.kind)
    return surfaces, kinds, triangulated, worst


def _block_shell(solid: BuildingSolid, written: np.ndarray, base: int):
    """The LoD 1.2 block of a solid (module docstring) as CityJSON surfaces and kinds, and its top's vertices
    (``written``: the solid's vertices as written; the top's are numbered after them, from ``base``): the
    ground face as it is, a wall on each of its outer edges, the top the ground turned over."""
    top = written[:, 2].max()
    grounds = [surface.rings for surface in solid.surfaces if surface.kind == GROUND]
    edges = {(ring[k], ring[(k + 1) % len(ring)]) for rings in grounds for ring in rings for k in range(len(ring))}
    used = sorted({int(v) for rings in grounds for ring in rings for v in ring})
    lifted = {vertex: base + len(written) + number for number, vertex in enumerate(used)}
    surfaces = [[[int(v) + base for v in ring] for ring in rings] for rings in grounds]
    kinds = [GROUND] * len(grounds)
    for a, b in sorted(edges):
        if (b, a) not in edges:  # an edge between two ground faces has no wall
            # The ground runs a -> b seen from below; the wall runs b -> a along its foot, seen from outside.
            surfaces.append([[int(b) + base, int(a) + base, lifted[int(a)], lifted[int(b)]]])
            kinds.append(WALL)
    surfaces += [[[lifted[int(v)] for v in reversed(ring)] for ring in rings] for rings in grounds]
    kinds += [ROOF] * len(grounds)
    tops = written[used].copy()
    tops[:, 2] = top
    return surfaces, kinds, tops


def _solid_geometry(lod: str, shell: list, surface_kinds: list) -> dict:
    kinds = sorted(SEMANTIC_TYPES)
    return {"type": "Solid", "lod": lod, "boundaries": [shell],
            "semantics": {"surfaces": [{"type": SEMANTIC_TYPES[k]} for k in kinds],
                          "values": [[kinds.index(kind) for kind in surface_kinds]]}}


def city_json(solids: dict, units: str = "metres", precision: float = 0.001, reference_system: str | None = None,
              offset=(0.0, 0.0, 0.0), attributes: dict | None = None) -> dict:
    """The CityJSON document of solids (name -> BuildingSolid), moved by ``offset`` (say, a block's origin in
    its CRS); ``attributes``: name -> more attributes of that building (``height_attributes``)."""
    if not solids:
        raise EngineError("no building solids to write as CityJSON")
    if not precision > 0:
        raise EngineError(f"CityJSON precision must be a positive length, not {precision}")
    for name, solid in solids.items():
        if not isinstance(solid, BuildingSolid):
            raise EngineError(f"{name!r} is not a building solid")
    offset = np.asarray(offset, dtype=np.float64)
    everything = np.concatenate([solid.vertices for solid in solids.values()]) + offset
    # A translate on the grid of the scale: documents merge (merge_city_json) by whole steps, exactly.
    translate = _decimal(np.floor(everything.min(axis=0) / precision) * precision, precision)
    objects, vertices, base = {}, [], 0
    for name, solid in solids.items():
        quantised = np.round((solid.vertices + offset - translate) / precision).astype(np.int64)
        shell, surface_kinds, triangulated, worst = _shell(solid, quantised * precision, base)
        block, block_kinds, tops = _block_shell(solid, quantised, base)
        objects[str(name)] = {
            "type": "Building",
            "attributes": {"aim2pc_units": units, **(attributes or {}).get(name, {}),
                           "aim2pc_roof_type": roof_type(solid), "aim2pc_roof_planes": int(len(solid.planes)),
                           "aim2pc_flat_fallback": bool(solid.flat_fallback),
                           "aim2pc_warnings": [str(warning) for warning in solid.warnings],
                           "aim2pc_off_plane": round(worst, 4),
                           "aim2pc_triangulated_faces": triangulated},
            "geometry": [_solid_geometry(LOD, shell, surface_kinds), _solid_geometry(BLOCK_LOD, block, block_kinds)],
        }
        vertices += [quantised, tops]
        base += len(quantised) + len(tops)
    return _document(objects, np.concatenate(vertices), translate, precision, reference_system)


def _decimal(values, precision: float) -> list:
    """Coordinates on the grid of ``precision`` as the decimals they stand for: 6617088.151, not the
    6617088.151000001 that the float arithmetic leaves (three digits more than the precision has)."""
    digits = max(int(np.ceil(-np.log10(precision))), 0) + 3
    return [round(float(value), digits) for value in values]


def _document(objects: dict, quantised: np.ndarray, translate, precision: float, reference_system) -> dict:
    real = quantised * precision + translate
    metadata = {"geographicalExtent": _decimal([*real.min(axis=0), *real.max(axis=0)], precision),
                "title": "AIM2PC building reconstructions"}
    if reference_system:
        metadata["referenceSystem"] = reference_system
    return {"type": "CityJSON", "version": "2.0",
            "transform": {"scale": [precision] * 3, "translate": _decimal(translate, precision)},
            "metadata": metadata, "CityObjects": objects, "vertices": quantised.tolist()}


def _renumber(boundaries, base):
    """Boundaries with each vertex index moved by ``base`` (a number) or mapped by it (a dict)."""
    if isinstance(boundaries, int):
        return base[boundaries] if isinstance(base, dict) else boundaries + base
    return [_renumber(part, base) for part in boundaries]


def merge_city_json(documents: list) -> dict:
    """One document of several of :func:`city_json` (one scale, one reference system), their city objects
    side by side: a block of its buildings' files."""
    if not documents:
        raise EngineError("no CityJSON documents to merge")
    scales = {tuple(document["transform"]["scale"]) for document in documents}
    systems = {document["metadata"].get("referenceSystem") for document in documents}
    if len(scales) != 1 or len(systems) != 1:
        raise EngineError("CityJSON documents with different scales or reference systems cannot be merged")
    precision = documents[0]["transform"]["scale"][0]
    translate = np.min([document["transform"]["translate"] for document in documents], axis=0)
    objects, vertices, base = {}, [], 0
    for document in documents:
        steps = np.round((np.asarray(document["transform"]["translate"]) - translate) / precision).astype(np.int64)
        vertices.append(np.asarray(document["vertices"], dtype=np.int64).reshape(-1, 3) + steps)
        for name, city_object in document["CityObjects"].items():
            if name in objects:
                raise EngineError(f"two buildings named {name!r} in the CityJSON documents to merge")
            geometry = [{**part, "boundaries": _renumber(part["boundaries"], base)}
                        for part in city_object["geometry"]]
            objects[name] = {**city_object, "geometry": geometry}
        base += len(vertices[-1])
    return _document(objects, np.concatenate(vertices), translate, precision, systems.pop())


def city_json_seq(document: dict) -> list:
    """A document as CityJSONSeq (CityJSON 2.0, as cjio and the 3D BAG stream it): first the document without
    its city objects and vertices (its transform and metadata), then one ``CityJSONFeature`` per city object,
    each with its own vertices (numbered from 0, under the first line's transform)."""
    vertices = np.asarray(document["vertices"], dtype=np.int64).reshape(-1, 3)
    lines = [{**document, "CityObjects": {}, "vertices": []}]
    for name, city_object in document["CityObjects"].items():
        used = sorted({vertex for part in city_object["geometry"] for vertex in _flat(part["boundaries"])})
        local = {vertex: number for number, vertex in enumerate(used)}
        geometry = [{**part, "boundaries": _renumber(part["boundaries"], local)} for part in city_object["geometry"]]
        lines.append({"type": "CityJSONFeature", "id": name, "CityObjects": {name: {**city_object, "geometry": geometry}},
                      "vertices": vertices[used].tolist()})
    return lines


def _flat(boundaries) -> list:
    if isinstance(boundaries, int):
        return [boundaries]
    return [vertex for part in boundaries for vertex in _flat(part)]


def write_seq(document: dict, path) -> list:
    """Write :func:`city_json_seq` of a document to ``path`` (atomically), one JSON text a line; returns the
    lines."""
    lines = city_json_seq(document)
    with atomic_path(path) as temporary:
        temporary.write_text("".join(json.dumps(line, separators=(",", ":")) + "\n" for line in lines))
    return lines


def write_document(document: dict, path) -> dict:
    """Write a CityJSON document to ``path`` (atomically); returns it."""
    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(document, separators=(",", ":")))
    return document


def write_cityjson(solids: dict, path, **options) -> dict:
    """Write :func:`city_json` of the solids to ``path`` (atomically); returns the document."""
    return write_document(city_json(solids, **options), path)
