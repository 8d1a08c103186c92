"""Building footprints from GeoJSON, GeoPackage, Shapefile or OpenStreetMap, reprojected to the
orthophoto's CRS, and drawn as masks.

GeoJSON is read by :func:`read_footprints` itself; the other formats through
GDAL's own drivers (pyogrio, :func:`read_ogr_footprints`), chosen by the
file's suffix (``OGR_FORMATS``).

GeoJSON is read as RFC 7946 says (WGS 84 longitude, latitude) unless the file
carries a ``crs`` member, as files written before RFC 7946 do
(``{"type": "name", "properties": {"name": "EPSG:25832"}}`` or the
``urn:ogc:def:crs:EPSG::25832`` form). When the orthophoto's CRS is unknown
(a world file without .prj), footprints must carry a ``crs`` member and are
taken to be in the orthophoto's CRS. A GeoPackage or Shapefile layer carries
its CRS (a Shapefile's ``.prj``); OpenStreetMap is WGS 84.

Of a GeoPackage or Shapefile the first layer of polygons is read; of an
OpenStreetMap extract (``.osm`` XML or ``.pbf``) GDAL's ``multipolygons``
layer (closed ways and multipolygon relations), keeping those tagged
``building=*`` (not ``building=no``), with every tag among their attributes
(GDAL's ``other_tags`` unpacked).

Ids (:func:`choose_ids`): the ``id_field`` given; else the features' own ids (GeoJSON's feature ``id``,
OSM's ``way/N``) where every feature has one and no two are alike; else the first id-like property
(``ID_PROPERTIES``, then any other named like an id, in the file's order) whose values are so (``osm_id``,
``name``...); else the own ids where there are some and the feature's order elsewhere (``building_00000``).
A GeoPackage's or Shapefile's feature id numbers its rows, so it is no id. Each id is made file-name-safe
(:func:`safe_id`); the list read says where they came from (``FootprintList.ids``).

A footprint is kept as it comes; :func:`clean_polygon` decides what batch
does with one: an invalid polygon is repaired with shapely's ``make_valid``,
of a multipolygon the largest part is kept (said in the building's reason),
and holes stay holes (courtyards stay courtyards in the mask).
"""
from __future__ import annotations

import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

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


# Properties that name a feature, the most telling first (lower case; compared so).
ID_PROPERTIES = ("id", "osm_id", "@id", "osm_way_id", "fid", "gml_id", "cleabs", "uuid", "guid", "identifier",
                 "building_id", "ref", "name")
ID_NAME = re.compile(r"(^|[_:@.\s-])id([_:@.\s-]|$)|^(objectid|gid|ogc_fid|uid)$", re.IGNORECASE)


@dataclass(frozen=True)
class IdChoice:
    """Where a footprint file's ids came from: ``field``, the property read (None: the features' own ids or
    their order), and ``source``: "given" (the id field asked for), "feature" (the features' own ids),
    "detected" (a property whose values name every feature once) or "order" (building_00000...)."""

    field: str | None
    source: str

    def as_dict(self) -> dict:
        return {"id_field": self.field, "id_from": self.source}


class FootprintList(list):
    """:func:`read_footprints`' footprints in the file's order, and ``ids``: where their ids came from."""

    def __init__(self, footprints, ids: IdChoice):
        super().__init__(footprints)
        self.ids = ids


def id_text(value) -> str:
    """A value as an id: a string's text or a whole number's digits; "" for anything else (empty, a
    measurement, a boolean, a list)."""
    if isinstance(value, str) or isinstance(value, (int, np.integer)) and not isinstance(value, (bool, np.bool_)):
        return str(value).strip()
    return ""


def names_every_feature(values) -> bool:
    texts = [id_text(value) for value in values]
    return bool(texts) and all(texts) and len(set(texts)) == len(texts)


def choose_ids(attributes: list, own: list, id_field: str | None = None) -> tuple[list, IdChoice]:
    """Each feature's raw id (its ``attributes``, its ``own`` id or None) and where they came from
    (module docstring)."""
    if id_field:
        return [properties.get(id_field) for properties in attributes], IdChoice(id_field, "given")
    if names_every_feature(own):
        return own, IdChoice(None, "feature")
    names = list(dict.fromkeys(name for properties in attributes for name in properties))
    known = sorted((name for name in names if name.lower() in ID_PROPERTIES),
                   key=lambda name: ID_PROPERTIES.index(name.lower()))
    for name in known + [name for name in names if name not in known and ID_NAME.search(name)]:
        values = [properties.get(name) for properties in attributes]
        if names_every_feature(values):
            return values, IdChoice(name, "detected")
    return own, IdChoice(None, "feature" if any(id_text(value) for value in own) else "order")


def named(footprints: list, raw_ids: list) -> list:
    """The footprints with their safe, unique ids (:func:`safe_id`) of ``raw_ids``."""
    taken: set = set()
    for index, (footprint, raw_id) in enumerate(zip(footprints, raw_ids)):
        footprint.id = safe_id(raw_id, index, taken)
    return footprints


MAX_ID_LENGTH = 100  # a file name's limit is 255 bytes: room for the longest suffix and a temporary's
RESERVED_NAMES = {"CON", "PRN", "AUX", "NUL", *(f"{kind}{n}" for kind in ("COM", "LPT") for n in range(1, 10))}


def safe_id(value, index: int, taken: set) -> str:
    """A building id that is a file name everywhere and unique (the id field's value, else the feature's
    index): letters, digits, ``_`` and ``-`` only (no ``.``, so no id and suffix can meet another's: ``H`` with
    ``.city.json`` and ``H.city`` with ``.json``); unique ignoring case (macOS and Windows file systems);
    shortened with a hash of the whole past MAX_ID_LENGTH; never a Windows device name. ``taken``: the
    lower-cased ids already given."""
    text = re.sub(r"[^A-Za-z0-9_-]+", "_", str(value)).strip("_") if value not in (None, "") else ""
    text = text or f"building_{index:05d}"
    if len(text) > MAX_ID_LENGTH:
        text = f"{text[:MAX_ID_LENGTH - 13]}_{hashlib.sha256(text.encode()).hexdigest()[:12]}"
    if text.upper() in RESERVED_NAMES:
        text += "_"
    unique, suffix = text, 1
    while unique.lower() in taken:
        suffix += 1
        unique = f"{text}_{suffix}"
    taken.add(unique.lower())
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


def read_footprints(path, target_crs: str | None, id_field: str | None = None) -> FootprintList:
    """Every feature of a footprint file, its geometry in ``target_crs``, its id (:func:`choose_ids`): GeoJSON
    here, the ``OGR_FORMATS`` through :func:`read_ogr_footprints`; one EngineError for a file that cannot be used at all (missing,
    not GeoJSON, a CRS that cannot be reprojected)."""
    path = Path(path)
    if path.suffix.lower() in OGR_FORMATS:
        return read_ogr_footprints(path, target_crs, id_field)
    if not path.is_file():
        raise EngineError(f"footprints not found: {path} (give a GeoJSON file of building polygons)")
    try:  # utf-8-sig: a byte-order mark, as some Windows tools write, is no part of the JSON
        document = json.loads(path.read_text(encoding="utf-8-sig"))  # the text is freed once parsed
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
    footprints, own = [], []
    features.reverse()  # taken from the end, each feature's JSON freed as its footprint is made: never both whole
    for index in range(len(features)):
        feature = features.pop()
        warnings = []
        if not isinstance(feature, dict):
            warnings.append(f"feature {index} is a {json_kind(feature)}, not a GeoJSON Feature")
            feature = {}
        properties = feature.get("properties")
        if not isinstance(properties, (dict, type(None))):
            warnings.append(f"its properties are a {json_kind(properties)}, not an object: no attribute is read")
        properties = dict(properties) if isinstance(properties, dict) else {}
        own.append(feature.get("id"))
        geometry, problem = read_geometry(feature.get("geometry"), transform)
        if warnings and problem == "the feature has no geometry":
            problem = warnings.pop()
        footprints.append(Footprint(id="", geometry=geometry, attributes=properties, problem=problem,
                                    warnings=warnings))
    raw_ids, ids = choose_ids([footprint.attributes for footprint in footprints], own, id_field)
    return FootprintList(named(footprints, raw_ids), ids)


# Suffix -> (format, the layer to read: None for the first layer of polygons), read with GDAL's drivers.
OGR_FORMATS = {".gpkg": ("GeoPackage", None), ".shp": ("Shapefile", None),
               ".osm": ("OpenStreetMap", "multipolygons"), ".pbf": ("OpenStreetMap", "multipolygons")}


def osm_tags(other_tags: str | None) -> dict:
    """GDAL's ``other_tags`` of an OSM feature (``"key"=>"value","key2"=>"value2"``, quotes escaped) as a dict."""
    def unescape(text):
        return re.sub(r"\\(.)", r"\1", text)

    pairs = re.findall(r'"((?:[^"\\]|\\.)*)"=>"((?:[^"\\]|\\.)*)"', other_tags or "")
    return {unescape(key): unescape(value) for key, value in pairs}


def read_ogr_footprints(path, target_crs: str | None, id_field: str | None = None) -> FootprintList:
    """The features of a GeoPackage, Shapefile or OpenStreetMap file (``OGR_FORMATS``; module docstring),
    read with GDAL's driver through pyogrio, as :func:`read_footprints` gives them: the id as
    :func:`choose_ids` finds it (OSM's own: ``way/N`` or ``relation/N``); the attributes (OSM: the tags); the geometry (2-D) in ``target_crs``. One EngineError for a file that
    cannot be read, a layer without polygons, a CRS that is missing or cannot be reprojected."""
    import pyogrio
    import pyogrio.raw
    import shapely
    from pyogrio.errors import DataLayerError, DataSourceError

    path = Path(path)
    kind, layer = OGR_FORMATS[path.suffix.lower()]
    if not path.is_file():
        raise EngineError(f"footprints not found: {path} (give a {kind} file of building polygons)")
    try:
        if layer is None:
            layers = [(name, geometry) for name, geometry in pyogrio.list_layers(path)]
            polygons = [name for name, geometry in layers if "polygon" in str(geometry).lower()]
            if not polygons:
                found = ", ".join(f"{name} ({geometry})" for name, geometry in layers) or "none"
                raise EngineError(f"footprints {path} have no layer of polygons (layers: {found}): give building "
                                  f"polygons")
            layer = polygons[0]
        info = pyogrio.read_info(path, layer=layer)
        _, _, geometries, columns = pyogrio.raw.read(path, layer=layer)[:4]
    except (DataSourceError, DataLayerError) as error:
        raise EngineError(f"footprints {path} cannot be read as {kind} ({error})") from None
    source_crs, names = info["crs"], list(info["fields"])
    if source_crs is None:
        raise EngineError(f"footprints {path} have no CRS (a Shapefile without its .prj?): put the .prj beside "
                          f"it, or save the layer with its CRS")
    if target_crs is None and kind == "OpenStreetMap":
        raise EngineError(f"the orthophoto has no CRS (a world file without .prj) and footprints {path} are "
                          f"OpenStreetMap's WGS 84: put the image's .prj beside it")
    transform = reprojection(source_crs, target_crs, path)
    footprints, own = [], []
    for index, wkb in enumerate(geometries):
        attributes = {name: value.item() if isinstance(value, np.generic) else value
                      for name, value in zip(names, (column[index] for column in columns))}
        if kind == "OpenStreetMap":
            attributes = {name: value for name, value in attributes.items()
                          if value is not None and name != "other_tags"} | osm_tags(attributes.get("other_tags"))
            if attributes.get("building", "no") == "no":
                continue  # land use, parks, building parts: not building outlines
            own.append(f"way/{attributes['osm_way_id']}" if attributes.get("osm_way_id") else
                       f"relation/{attributes.get('osm_id')}")
        else:
            own.append(None)  # a GeoPackage's or Shapefile's feature id numbers its rows
        geometry = None
        try:
            if wkb is not None:
                geometry = shapely.force_2d(shapely.from_wkb(wkb))
                if geometry.geom_type == "MultiPolygon" and len(geometry.geoms) == 1:
                    geometry = geometry.geoms[0]  # the drivers' promotion to multi (OSM's layer, Shapefiles)
                if transform is not None:
                    geometry = shapely.transform(geometry, transform)
        except (ValueError, TypeError, shapely.errors.GEOSException):
            geometry = None  # recorded by batch as "not a polygon"
        footprints.append(Footprint(id="", geometry=geometry, attributes=attributes))
    if not footprints:
        tagged = " tagged building=*" if kind == "OpenStreetMap" else ""
        raise EngineError(f"footprints {path} have no features{tagged} in layer {layer!r}: give a file of "
                          f"building outlines")
    raw_ids, ids = choose_ids([footprint.attributes for footprint in footprints], own, id_field)
    return FootprintList(named(footprints, raw_ids), ids)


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
    (col, row) of the orthophoto: a pixel is set exactly when its centre is inside the polygon (shapely's
    ``contains``: holes and the boundary itself are out), so the mask's area is the polygon's within its
    outline's pixels."""
    import shapely
    from shapely.geometry import Polygon

    def ring(coordinates):  # crop pixel coordinates, pixel edges at integers
        return to_pixels(np.asarray(coordinates)[:, :2]) - np.asarray(origin, dtype=np.float64)

    in_pixels = Polygon(ring(polygon.exterior.coords), [ring(hole.coords) for hole in polygon.interiors])
    shapely.prepare(in_pixels)
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    return shapely.contains_xy(in_pixels, cols + 0.5, rows + 0.5)
