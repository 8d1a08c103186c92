"""The heights a building object carries (custom properties, metres above the ground), as Import City Block
and Reconstruct at true size write them, and moving its mesh onto new ones (Set Building Heights)."""
from __future__ import annotations

import numpy as np

from .scene import HEIGHT_ATTRIBUTE, SOLID_KINDS

# What the image's reading adds (its uncertainty, or why it did not decide): gone once the user sets heights.
READING_PROPERTIES = ("aim2pc_eave_sigma", "aim2pc_top_sigma", "aim2pc_height_reason", "aim2pc_height_cues")
# What says how high a building is and where that came from; a building object carries the eave and top.
HEIGHT_PROPERTIES = ("aim2pc_base_height", "aim2pc_eave_height", "aim2pc_top_height", "aim2pc_height_source",
                     "aim2pc_base_altitude", *READING_PROPERTIES)
# The record's height_source (engine.heights.rule) in the panel's words.
SOURCE_WORDS = {"user": "given by you", "surface": "the surface model", "attributes": "the footprint's attributes",
                "image": "read from its shadow", "neighbours": "its neighbours with known heights",
                "default": "the default (2 storeys, 30° roof)"}


def carries_heights(obj) -> bool:
    return obj is not None and obj.type == "MESH" and all(
        key in obj for key in ("aim2pc_eave_height", "aim2pc_top_height"))


def picked_buildings(context) -> list:
    """The active and selected objects that carry heights, the active one first."""
    return [obj for obj in [context.active_object, *context.selected_objects] if carries_heights(obj)]


def copy_heights(source, target) -> None:
    for key in HEIGHT_PROPERTIES:
        if key in source:
            target[key] = source[key]


def same_building(obj) -> list:
    """``obj`` and the objects of its collections that are the same building (its cloud beside its solid):
    carrying heights, with the same ``aim2pc_id`` (Reconstruct's objects have none: one building a
    collection)."""
    found = [obj]
    for collection in obj.users_collection:
        found += [other for other in collection.objects if other is not obj and carries_heights(other)
                  and other.get("aim2pc_id") == obj.get("aim2pc_id") and other not in found]
    return found


def move_mesh_heights(mesh, rescale) -> None:
    """Each vertex's local z (metres above the ground, as the building was built) through ``rescale(z,
    on_roof)``, ``on_roof`` marking the vertices of roof faces (none for a cloud), and the height attribute
    with it."""
    co = np.empty(len(mesh.vertices) * 3, dtype=np.float32)
    mesh.vertices.foreach_get("co", co)
    co = co.reshape(-1, 3)
    on_roof = np.zeros(len(mesh.vertices), dtype=bool)
    roof = SOLID_KINDS.index("roof")
    for polygon in mesh.polygons:
        if polygon.material_index == roof:
            on_roof[list(polygon.vertices)] = True
    co[:, 2] = rescale(co[:, 2].astype(np.float64), on_roof if len(mesh.polygons) else None)
    mesh.vertices.foreach_set("co", co.ravel())
    attribute = mesh.attributes.get(HEIGHT_ATTRIBUTE)
    if attribute is not None and attribute.domain == "POINT" and attribute.data_type == "FLOAT":
        attribute.data.foreach_set("value", np.ascontiguousarray(co[:, 2]))
    mesh.update()
