"""A scene's georeference as BlenderGIS keeps it: the custom properties ``SRID`` (the CRS as an EPSG code
string, "EPSG:32616"), ``crs x`` and ``crs y`` (the scene origin in that CRS's metres); every object stands
at its CRS coordinates minus that origin.

The add-on writes all three or none. A scene may hold a CRS without an origin (BlenderGIS sets them
apart), so reading gives each on its own. CRSs are compared through pyproj, never as strings: "EPSG:32633",
"epsg:32633" and its WKT are one CRS. bpy-free: ``scene`` is anything with ``get``, ``in`` and item
assignment (a Blender ID, a dict).

A single image that is a GeoTIFF (or has a world file) georeferences the scene too: ``image_georeference``
reads its GSD, CRS and top-left corner (the scene origin of a reconstruction, whose frame starts there).
"""
from __future__ import annotations

from dataclasses import dataclass

from . import bridge

SRID, CRS_X, CRS_Y = "SRID", "crs x", "crs y"
KEYS = (SRID, CRS_X, CRS_Y)


@dataclass(frozen=True)
class Georeference:
    crs: str | None  # the scene's SRID, as written
    origin: tuple | None  # (crs x, crs y), None unless both are there


def read_georeference(scene) -> Georeference:
    crs = scene.get(SRID)
    origin = (float(scene[CRS_X]), float(scene[CRS_Y])) if CRS_X in scene and CRS_Y in scene else None
    return Georeference(None if crs is None else str(crs), origin)


def srid(crs) -> str:
    """``crs`` (any spelling pyproj reads) as BlenderGIS's SRID: "EPSG:<code>" where it has one, else as given."""
    import pyproj

    code = pyproj.CRS.from_user_input(crs).to_epsg()
    return f"EPSG:{code}" if code is not None else str(crs)


def write_georeference(scene, crs, origin) -> None:
    """Georeference ``scene`` in ``crs`` with the origin ``(x, y)``: all three keys, checked before any is set."""
    if crs is None or origin is None:
        raise ValueError("a georeference needs both a CRS and an origin")
    values = {SRID: srid(crs), CRS_X: float(origin[0]), CRS_Y: float(origin[1])}
    for key, value in values.items():
        scene[key] = value


def same_crs(a, b) -> bool:
    """Whether two CRSs, in any spellings pyproj reads (EPSG code, WKT, PROJ string), are the same one."""
    import pyproj

    return pyproj.CRS.from_user_input(a) == pyproj.CRS.from_user_input(b)


@dataclass(frozen=True)
class ImageGeoreference:
    """Where a single georeferenced image (a GeoTIFF, or a photo with its world file) lies."""

    gsd: float  # metres per pixel
    crs: str | None  # WKT, or None for a world file without its .prj
    corner: tuple  # (x, y) of the image's top-left corner in the CRS


_images: dict = {}  # (path, size, mtime) -> ImageGeoreference or None: the panel asks on every redraw


def image_georeference(path) -> ImageGeoreference | None:
    """The georeference of the image at ``path``, None for a plain photo (or where the engine's packages are
    missing: the engine's own check then names them)."""
    import os
    from pathlib import Path

    try:
        status = os.stat(path)
        orthophoto = bridge.engine("geo.orthophoto")
    except (OSError, ImportError):
        return None
    key = (os.path.abspath(path), status.st_size, status.st_mtime_ns)
    if key not in _images:
        suffix = os.path.splitext(path)[1].lower()
        found = None
        if orthophoto.world_file(Path(path)) is not None or suffix in (".tif", ".tiff"):
            try:  # the headers alone: an orthophoto of any size answers at once
                georeference = orthophoto.read_orthophoto_header(path)
            except bridge.engine("errors").EngineError:
                georeference = None  # a TIFF without a georeference: a plain photo
            if georeference is not None:
                a, _, c, _, _, f = georeference.transform
                found = ImageGeoreference(georeference.gsd, georeference.crs, (float(c), float(f)))
        _images[key] = found
    return _images[key]
