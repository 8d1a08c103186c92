"""Building footprints from GeoJSON, reprojected to the orthophoto's CRS, and drawn as masks.

GeoJSON is read as RFC 7946 says (WGS 84 longitude, latitude) unless the file
carries a ``crs`` member, as files written before RFC 7946 do
(``{"type": "name", "properties": {"name": "EPSG:25832"}}`` or the
``urn:ogc:def:crs:EPSG::25832`` form). When the orthophoto's CRS is unknown
(a world file without .prj), footprints must carry a ``crs`` member and are
taken to be in the orthophoto's CRS.

A footprint is kept as it comes; :func:`clean_polygon` decides what batch
does with one: an invalid polygon is repaired with shapely's ``make_valid``,
of a multipolygon the largest part is kept (said in the building's reason),
and holes stay holes (courtyards stay courtyards in the mask).
"""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..errors import EngineError

WGS84 = "EPSG:4326"


@dataclass
class Footprint:
    id: str
    geometry: object  # shapely geometry in the orthophoto's CRS (None when the feature had none)
    attributes: dict = field(default_factory=dict)
    problem: str | None = None  # why geometry is None: what was wrong with the feature's geometry
    warnings: list = field(default_factory=list)  # what was wrong with the rest of the feature (ignored)


def safe_id(value, index: int, taken: set) -> str:
    """A file-name-safe, unique building id (the id field's value, else the feature's index)."""
    text = re.sub(r"[^A-Za-z0-9._-]+", "_", str(value)).strip("._") if value not in (None, "") else ""
    text = text or f"building_{index:05d}"
    unique, suffix = text, 1
    while unique in taken:
        suffix += 1
        unique = f"{text}_{suffix}"
    taken.add(unique)
    return unique


def geojson_crs(document: dict, path) -> str | None:
    member = document.get("crs")
    if member is None:
        return None
    name = (member.get("properties") or {}).get("name") if isinstance(member, dict) else None
    if not name:
        raise EngineError(f"footprints {path} have a 'crs' member without a name: give {{'type': 'name', "
                          f"'properties': {{'name': 'EPSG:XXXX'}}}} or drop it for WGS 84")
    match = re.search(r"EPSG:+(?:[0-9.]*:)?(\d+)$", name) or re.search(r"CRS(84)$", name)
    if match and match.group(1) == "84":
        return WGS84
    return f"EPSG:{match.group(1)}" if match else name


def read_footprints(path, target_crs: str | None, id_field: str | None = None) -> list[Footprint]:
    """Every feature of a GeoJSON file, its geometry in ``target_crs``; one EngineError for a file that
    cannot be used at all (missing, not GeoJSON, a CRS that cannot be reprojected)."""
    path = Path(path)
    if not path.is_file():
        raise EngineError(f"footprints not found: {path} (give a GeoJSON file of building polygons)")
    try:  # utf-8-sig: a byte-order mark, as some Windows tools write, is no part of the JSON
        document = json.loads(path.read_text(encoding="utf-8-sig"))
    except (ValueError, UnicodeDecodeError, RecursionError) as error:
        raise EngineError(f"footprints {path} are not GeoJSON ({str(error).splitlines()[0][:200]})") from None
    except OSError as error:
        raise EngineError(f"cannot read footprints {path}: {error.strerror or error}") from None
    if not isinstance(document, dict) or document.get("type") not in ("FeatureCollection", "Feature"):
        raise EngineError(f"footprints {path} are not a GeoJSON FeatureCollection")
    features = document.get("features", []) if document["type"] == "FeatureCollection" else [document]
    if not isinstance(features, list):
        raise EngineError(f"footprints {path}: 'features' is a {json_kind(features)}, not a list of features")
    source_crs = geojson_crs(document, path)
    transform = reprojection(source_crs, target_crs, path)
    taken: set = set()
    footprints = []
    for index, feature in enumerate(features):
        warnings = []
        if not isinstance(feature, dict):
            warnings.append(f"feature {index} is a {json_kind(feature)}, not a GeoJSON Feature")
            feature = {}
        properties = feature.get("properties")
        if not isinstance(properties, (dict, type(None))):
            warnings.append(f"its properties are a {json_kind(properties)}, not an object: no attribute is read")
        properties = dict(properties) if isinstance(properties, dict) else {}
        raw_id = properties.get(id_field) if id_field else feature.get("id", properties.get("id"))
        geometry, problem = read_geometry(feature.get("geometry"), transform)
        if warnings and problem == "the feature has no geometry":
            problem = warnings.pop()
        footprints.append(Footprint(id=safe_id(raw_id, index, taken), geometry=geometry, attributes=properties,
                                    problem=problem, warnings=warnings))
    return footprints


def json_kind(value) -> str:
    """What a JSON value is, in words."""
    kinds = {dict: "object", list: "list", str: "string", bool: "boolean", int: "number", float: "number"}
    return "null" if value is None else kinds.get(type(value), type(value).__name__)


def read_geometry(raw, transform):
    """(a shapely geometry in the target CRS, None) for a feature's GeoJSON geometry, or (None, what is wrong
    with it): each problem worded on its own, for the building's record."""
    import shapely
    from shapely.geometry import shape

    if raw is None:
        return None, "the feature has no geometry"
    if not isinstance(raw, dict):
        return None, f"its geometry is a {json_kind(raw)}, not a GeoJSON geometry object"
    kind = raw.get("type")
    if not isinstance(kind, str):
        return None, "its geometry has no 'type'"
    try:
        geometry = shape(raw)
    except shapely.errors.GeometryTypeError:
        return None, f"unknown geometry type {kind!r}"
    except KeyError as error:
        return None, f"its {kind} has no {error.args[0]!r} member"
    except (ValueError, TypeError, AttributeError, IndexError, shapely.errors.GEOSException) as error:
        text = str(error)
        if "could not convert" in text:
            return None, f"its {kind}'s coordinates are not numbers"
        if "at least 4 coordinates" in text:
            return None, f"its {kind} has a ring of fewer than 4 positions (3 corners and the first again)"
        if "closed" in text:
            return None, f"its {kind} has a ring that does not close (or coordinates that are not finite)"
        if "inhomogeneous" in text:
            return None, f"its {kind} mixes positions of different lengths"
        return None, f"its {kind}'s coordinates are not nested as GeoJSON says ({text[:120]})"
    if geometry.is_empty:
        return None, f"its {kind} is empty"
    if not np.isfinite(shapely.get_coordinates(geometry)).all():
        return None, f"its {kind} has coordinates that are not finite numbers"
    if transform is not None:
        geometry = shapely.transform(geometry, transform)
        if not np.isfinite(shapely.get_coordinates(geometry)).all():
            return None, f"its {kind} lies outside the area its CRS can be reprojected from"
    return geometry, None


def reprojection(source_crs: str | None, target_crs: str | None, path):
    """A vectorised (N, 2) -> (N, 2) function from the footprints' CRS to the image's, or None for none."""
    from pyproj import CRS, Transformer
    from pyproj.exceptions import CRSError

    if target_crs is None:
        if source_crs is None:
            raise EngineError(f"the orthophoto has no CRS (a GeoTIFF without one, or a world file without .prj) and "
                              f"footprints {path} are in WGS 84: give the image its CRS (a .prj beside it), or give "
                              f"footprints with a 'crs' member")
        return None  # taken to be in the orthophoto's CRS (module docstring)
    try:
        source = CRS.from_user_input(source_crs or WGS84)
        target = CRS.from_user_input(target_crs)
    except CRSError as error:
        raise EngineError(f"footprints {path}: unknown CRS {source_crs!r} ({error})") from None
    if source == target:
        return None
    try:
        transformer = Transformer.from_crs(source, target, always_xy=True)
    except Exception as error:  # noqa: BLE001 - PROJ raises its own types
        raise EngineError(f"footprints {path} cannot be reprojected from {source.name} to {target.name}: "
                          f"{error}") from None

    def transform(xy):  # shapely.transform's (N, 2) coordinates
        x, y = transformer.transform(xy[:, 0], xy[:, 1])
        return np.column_stack([x, y])

    return transform


def clean_polygon(geometry):
    """(polygon, notes) for a footprint geometry, or (None, reason) when there is no area to reconstruct."""
    import shapely
    from shapely.geometry import MultiPolygon, Polygon

    if geometry is None or geometry.is_empty:
        return None, "no geometry"
    notes = []
    if not geometry.is_valid:
        repaired = shapely.make_valid(geometry)
        polygons = [g for g in getattr(repaired, "geoms", [repaired]) if isinstance(g, (Polygon, MultiPolygon))]
        parts = [p for g in polygons for p in getattr(g, "geoms", [g]) if p.area > 0]
        if not parts:
            return None, f"invalid polygon ({shapely.is_valid_reason(geometry)}) that make_valid cannot repair"
        geometry = MultiPolygon(parts) if len(parts) > 1 else parts[0]
        notes.append(f"invalid polygon repaired with make_valid ({shapely.is_valid_reason(geometry) or 'ok'})")
    if isinstance(geometry, MultiPolygon):
        parts = sorted(geometry.geoms, key=lambda p: p.area, reverse=True)
        notes.append(f"multipolygon: kept the largest of its {len(parts)} parts")
        geometry = parts[0]
    if not isinstance(geometry, Polygon):
        return None, f"not a polygon but a {geometry.geom_type}"
    if geometry.interiors:
        notes.append(f"{len(geometry.interiors)} courtyard(s) kept as holes")
    return geometry, "; ".join(notes) or None


def rasterise(polygon, to_pixels, origin, shape) -> np.ndarray:
    """A polygon (CRS coordinates) as a boolean mask of ``shape`` whose top-left pixel is ``origin``
    (col, row) of the orthophoto; a pixel is set when its centre is inside, holes cleared."""
    mask = np.zeros(shape, np.uint8)

    def ring(coordinates):
        pixels = to_pixels(np.asarray(coordinates)[:, :2]) - np.asarray(origin, dtype=np.float64)
        return np.round((pixels - 0.5) * 16).astype(np.int32)

    cv2.fillPoly(mask, [ring(polygon.exterior.coords)], 1, lineType=cv2.LINE_8, shift=4)
    for interior in polygon.interiors:
        cv2.fillPoly(mask, [ring(interior.coords)], 0, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)
