"""The Surface Model settings that Import City Block and Reconstruct share: a file of heights (an nDSM, a DSM
with its Terrain, or a LAS/LAZ LiDAR cloud), what kind it is (chosen, or inferred from the file's extension),
and whether the buildings stand at their ground's altitude or on a flat ground.

``surface_settings`` turns the panel's fields into the engine's (``ndsm``, ``dsm`` + ``dtm``, ``lidar``), or one
line in the panel's words; ``describe_surface`` is what the panel shows under the field: the file's kind, size
and CRS from its header alone (a raster's or a LAS file's first bytes, never its cells or points), cached by
path, size and modification time because the panel asks on every redraw.
"""
from __future__ import annotations

import os

import bpy
from bpy.props import BoolProperty, EnumProperty, StringProperty

from .ui import draw_wrapped

LIDAR_SUFFIXES = (".las", ".laz")
KINDS = (("AUTO", "From the File", "LAS/LAZ: a LiDAR cloud; a raster: an nDSM, or a DSM when a Terrain is given"),
         ("NDSM", "nDSM (Heights)", "A raster of heights above the ground"),
         ("DSM", "DSM + Terrain", "A raster of the surface's altitudes, with the Terrain (DTM) under it"),
         ("LIDAR", "LiDAR Cloud", "A LAS/LAZ cloud (classified ground 2, building 6, or ground-filtered)"))
KIND_LABELS = {"NDSM": "nDSM", "DSM": "DSM", "LIDAR": "LiDAR cloud"}


class SurfaceInputs:
    """The fields, as annotations for an operator or a property group."""

    surface_model: StringProperty(name="Surface Model", subtype="FILE_PATH",
                                  description="Measured heights: an nDSM or DSM (GeoTIFF) or a LiDAR cloud "
                                              "(LAS/LAZ); each building's eave and top come from it inside its "
                                              "footprint, before the attributes and the image (empty: none)")
    surface_kind: EnumProperty(name="Kind", items=KINDS, default="AUTO",
                               description="What the Surface Model file holds")
    terrain: StringProperty(name="Terrain", subtype="FILE_PATH",
                            description="The ground's altitudes (DTM, GeoTIFF) under a DSM: heights are their "
                                        "difference, and each building gets its ground altitude")
    at_altitude: BoolProperty(name="Place at Altitude", default=False,
                              description="Stand each building at its ground's altitude, as the Terrain or the "
                                          "LiDAR gives it (off: every building on a flat ground at 0)")


def surface_kind(kind: str, surface: str, terrain: str) -> str:
    """The kind in use: the chosen one, or inferred from the file's extension and whether a Terrain is given."""
    if kind != "AUTO":
        return kind
    if surface.lower().endswith(LIDAR_SUFFIXES):
        return "LIDAR"
    return "DSM" if terrain else "NDSM"


def surface_settings(kind: str, surface: str, terrain: str) -> "tuple[dict | None, str]":
    """The engine's settings for the panel's Surface Model (absolute paths, '' where not given), or None and
    one line naming the field to fix."""
    if not surface:
        return ({}, "") if not terrain else (None, "A Terrain is given without a Surface Model: choose the DSM "
                                                   "it lies under, or clear the Terrain")
    if not os.path.isfile(surface):
        return None, f"Surface Model not found: {surface}"
    chosen = surface_kind(kind, surface, terrain)
    if chosen == "DSM":
        if not terrain:
            return None, "A DSM needs its Terrain (the ground's altitudes): choose the DTM, or set Kind to nDSM"
        if not os.path.isfile(terrain):
            return None, f"Terrain not found: {terrain}"
        return {"dsm": surface, "dtm": terrain}, ""
    if terrain:
        return None, (f"The Terrain is used with a DSM only, and the Surface Model is read as an "
                      f"{KIND_LABELS[chosen]}: set Kind to DSM + Terrain, or clear the Terrain")
    return ({"lidar": surface} if chosen == "LIDAR" else {"ndsm": surface}), ""


_headers: dict = {}  # (path, size, mtime, kind) -> (text, is a problem)


def describe_surface(path: str, kind: str) -> "tuple[str, bool]":
    """One line about the Surface Model (or Terrain) file for the panel, from its header, and whether it is a
    problem; ('', False) where no file is given."""
    if not path:
        return "", False
    try:
        status = os.stat(path)
    except OSError:
        return f"Not found: {path}", True
    key = (os.path.abspath(path), status.st_size, status.st_mtime_ns, kind)
    if key not in _headers:
        _headers[key] = lidar_header(path) if kind == "LIDAR" else raster_header(path, KIND_LABELS.get(kind, kind))
    return _headers[key]


def raster_header(path: str, label: str) -> "tuple[str, bool]":
    try:
        import rasterio
    except ImportError:
        return "", False  # the engine's packages are missing: the panel says so above
    try:
        with rasterio.open(path) as dataset:  # the header: size, CRS, transform; no cell is read
            crs = dataset.crs
            crs = None if crs is None else f"EPSG:{crs.to_epsg()}" if crs.to_epsg() else crs.to_string()
            width, height, cell = dataset.width, dataset.height, abs(dataset.transform.a)
    except Exception as error:  # noqa: BLE001 - any unreadable file is the same one line
        return f"Cannot read {os.path.basename(path)} as a raster: {str(error).splitlines()[0]}", True
    if crs is None:
        return f"{os.path.basename(path)} has no CRS: give a GeoTIFF with its CRS", True
    return f"{label}: {width} x {height} cells of {cell:g} m, {crs}", False


def lidar_header(path: str) -> "tuple[str, bool]":
    try:
        import laspy
    except ImportError:
        return "", False
    try:
        with laspy.open(path) as reader:  # the header alone
            header = reader.header
            count = int(header.point_count)
            crs = header.parse_crs()
    except Exception as error:  # noqa: BLE001
        return f"Cannot read {os.path.basename(path)} as LAS/LAZ: {str(error).splitlines()[0]}", True
    code = crs.to_epsg() if crs is not None else None
    where = (", no CRS in its header (the orthophoto's assumed)" if crs is None else
             f", EPSG:{code}" if code is not None else f", {crs.name}")
    return f"LiDAR cloud: {count:,} points{where}", False


def absolute(path: str) -> str:
    return os.path.normpath(bpy.path.abspath(path.strip())) if path.strip() else ""


def draw_surface_model(layout, settings) -> None:
    """Surface Model, its Kind, the Terrain where it is a DSM's, each file's header in one line, and the
    placement (shared with Reconstruct's panel)."""
    box = layout.box()
    box.prop(settings, "surface_model")
    surface, terrain = absolute(settings.surface_model), absolute(settings.terrain)
    if not surface and not terrain:
        return
    box.prop(settings, "surface_kind")
    kind = surface_kind(settings.surface_kind, surface, terrain)
    text, problem = describe_surface(surface, kind)
    if text:
        draw_wrapped(box, text, 44, "ERROR" if problem else "INFO", alert=problem)
    if kind == "DSM" or terrain:
        box.prop(settings, "terrain")
        text, problem = describe_surface(terrain, "Terrain")
        if text:
            draw_wrapped(box, text, 44, "ERROR" if problem else "INFO", alert=problem)
    row = box.row()
    row.enabled = kind != "NDSM"  # an nDSM holds heights alone: no ground altitude to stand on
    row.prop(settings, "at_altitude")
