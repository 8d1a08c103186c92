"""A city block built into the scene: one collection, the orthophoto plane, the buildings as LoD2 solids
(roofs textured with the orthophoto seen from above, plain walls and ground) and/or point clouds (the height
material), one object each or joined into one, a sun (the photo's, where the manifest knows it) and a sky
where the scene has none, and the scene's georeference (``common.georef``).

Every object stands at its CRS coordinates minus the scene's origin. A scene that already has an origin
in the same CRS keeps it; one in another CRS is refused.
"""
from __future__ import annotations

import json
import os

import bpy
import numpy as np

from ..common.errors import panel_words
from ..common.georef import read_georeference, same_crs, write_georeference
from ..common.heights import READING_PROPERTIES
from ..common.scene import (Builder, aim_sun, cloud_mesh, ground_plane, height_material, light_the_scene, load_image,
                            photo_material, photo_sun, point_radius, points_node_group, set_modifier_input,
                            show_photo_colours, solid_materials, solid_mesh, unique_name)

MERGE_ABOVE = 300  # buildings: above this, Automatic joins them into one object (keeps the viewport and undo fast)


def scene_origin(scene, manifest: dict) -> tuple:
    """The scene's georeferenced origin for this block (its own, if it has one in the block's CRS)."""
    current = read_georeference(scene)
    if current.crs is not None and manifest["crs"] is not None and not same_crs(current.crs, manifest["crs"]):
        raise ValueError(f"the scene is georeferenced in {current.crs} but the block is in {manifest['crs']}: "
                         f"import it into another scene")
    if current.crs is not None and current.origin is not None:
        return current.origin
    return tuple(float(v) for v in manifest["origin"])


def building_properties(obj, entry: dict, solid=None) -> None:
    """What a building object carries: its id, heights and their source, its centroid and every warning (its
    record's and its solid's)."""
    obj["aim2pc_id"] = entry["id"]
    obj["aim2pc_base_height"] = float(entry.get("base_height") or 0.0)  # where its walls start (min_height)
    obj["aim2pc_eave_height"] = float(entry["eave_height"])
    obj["aim2pc_top_height"] = float(entry["top_height"])
    obj["aim2pc_height_source"] = entry.get("height_source") or "unknown"
    for key in (*READING_PROPERTIES, "aim2pc_base_altitude"):  # a building read again keeps none of its last
        if key in obj:
            del obj[key]
    for key in ("eave_sigma", "top_sigma", "base_altitude"):  # the reading's uncertainty; the ground's altitude
        if entry.get(key) is not None:
            obj[f"aim2pc_{key}"] = float(entry[key])
    if entry.get("height_reason"):  # why the surface model or the image gave no heights, in the panel's words
        obj["aim2pc_height_reason"] = panel_words(entry["height_reason"])
    if entry.get("height_cues"):  # which of the image's cues gave them: shadow, lean or both
        obj["aim2pc_height_cues"] = entry["height_cues"]
    obj["aim2pc_centroid"] = [float(v) for v in entry["centroid"]]
    # The record's warnings hold its footprint's (cut by the image edge...), its heights' and its solid's.
    warnings = ([entry["reason"]] if entry.get("reason") else []) + list(entry.get("warnings") or ())
    if solid is not None:
        obj["aim2pc_roof_planes"] = int(len(solid.planes))
        obj["aim2pc_flat_fallback"] = bool(solid.flat_fallback)
        warnings += [warning for warning in solid.warnings if warning not in warnings]
    obj["aim2pc_warnings"] = "; ".join(warnings)


class Placement:
    """Where a block's buildings stand in the scene: x, y at their CRS coordinates minus the scene's origin; z at
    their ground's altitude (``at_altitude``, where the record has a ``base_altitude``) or on a flat ground at 0.
    At altitude, the orthophoto (which has no altitude of its own) and a building whose ground is not known
    stand at the lowest known ground, under every building."""

    def __init__(self, scene, manifest: dict, at_altitude: bool):
        self.origin = scene_origin(scene, manifest)
        self.shift = np.array(manifest["origin"], dtype=np.float64) - self.origin  # block frame -> scene frame
        known = [entry["base_altitude"] for entry in manifest["buildings"]
                 if entry["status"] == "done" and entry.get("base_altitude") is not None] if at_altitude else []
        self.at_altitude = bool(known)
        self.floor = float(min(known)) if known else 0.0
        left, bottom, right, top = manifest["orthophoto"]["bounds"]
        self.photo_frame = (left - self.origin[0], bottom - self.origin[1], right - left, top - bottom)

    def ground(self, entry) -> float:
        altitude = entry.get("base_altitude") if self.at_altitude else None
        return float(altitude) if altitude is not None else self.floor

    def location(self, entry) -> tuple:
        return entry["centroid"][0] - self.origin[0], entry["centroid"][1] - self.origin[1], self.ground(entry)


def building_solid(builder: Builder, placement: Placement, entry: dict, solid, materials):
    """A building's solid as its own mesh, standing at its location (its vertices relative to it)."""
    x, y, _ = placement.location(entry)
    local = (placement.shift[0] - x, placement.shift[1] - y)
    return solid_mesh(builder, entry["id"], [(solid, local)], materials, placement.photo_frame, (x, y))


def building_cloud(builder: Builder, placement: Placement, label: str, entry: dict, points: np.ndarray):
    """A building's cloud (block frame, z above its ground) as its own mesh, relative to its location."""
    location = np.asarray(placement.location(entry))
    return cloud_mesh(builder, label, points + [*placement.shift, 0.0] - [*location[:2], 0.0], points[:, 2])


def build_block(scene, manifest: dict, clouds: dict, directory: str, merge: str = "AUTO", solids: dict | None = None,
                at_altitude: bool = False) -> dict:
    """One collection: orthophoto plane, the buildings' solids (``solids``: id -> BuildingSolid in the block
    frame) and/or clouds (``clouds``: id -> points), separate or joined, placed as ``Placement`` says;
    georeference keys. Everything or nothing: on failure what was made is removed and the scene's keys are
    untouched."""
    solids = solids or {}
    builder = Builder()
    name = unique_name(f"Block {os.path.splitext(os.path.basename(manifest['image']))[0]}")
    placement = Placement(scene, manifest, at_altitude)
    origin, shift = placement.origin, placement.shift
    done = [entry for entry in manifest["buildings"] if entry["status"] == "done"]
    merged = merge == "MERGED" or (merge == "AUTO" and len(done) > MERGE_ABOVE)
    both = bool(clouds) and bool(solids)
    try:
        collection = builder.keep(bpy.data.collections.new(name))
        photo_path = os.path.join(directory, manifest["orthophoto"]["file"])
        image = load_image(builder, photo_path)
        left, bottom, right, top = manifest["orthophoto"]["bounds"]
        plane_material = photo_material(builder, f"{name} orthophoto", image)
        plane = builder.keep(bpy.data.objects.new(f"{name} orthophoto", ground_plane(
            builder, f"{name} orthophoto", right - left, top - bottom, plane_material)))
        plane.location = (left - origin[0], top - origin[1], placement.floor)
        collection.objects.link(plane)
        objects = []

        def stand(entry) -> tuple:  # a joined building's offset from the block frame into the scene
            return shift[0], shift[1], placement.ground(entry)

        if solids:
            materials = solid_materials(builder, name, image)
            built = [entry for entry in done if entry["id"] in solids]
            if merged and built:
                mesh = solid_mesh(builder, f"{name} solids", [(solids[e["id"]], stand(e)) for e in built],
                                  materials, placement.photo_frame)
                obj = builder.keep(bpy.data.objects.new(f"{name} solids", mesh))
                obj["aim2pc_building_ids"] = json.dumps([entry["id"] for entry in built])
                collection.objects.link(obj)
                objects.append(obj)
            else:
                for entry in built:
                    obj = builder.keep(bpy.data.objects.new(entry["id"], building_solid(
                        builder, placement, entry, solids[entry["id"]], materials)))
                    obj.location = placement.location(entry)
                    building_properties(obj, entry, solids[entry["id"]])
                    collection.objects.link(obj)
                    objects.append(obj)

        if clouds:
            all_points = [clouds[entry["id"]] for entry in done]
            stacked = np.concatenate(all_points) if all_points else np.zeros((0, 3))
            high = max([entry["top_height"] for entry in done], default=1.0)
            height_mat = height_material(builder, f"{name} height", 0.0, high)
            radius = point_radius(all_points[0]) if all_points else 0.1
            group = points_node_group(builder, f"{name} points", radius)

            def add_cloud(label: str, mesh, location) -> object:
                obj = builder.keep(bpy.data.objects.new(label, mesh))
                obj.location = tuple(float(v) for v in location)
                modifier = obj.modifiers.new("AIM2PC Points", "NODES")
                modifier.node_group = group
                set_modifier_input(modifier, group, "Radius", radius)
                set_modifier_input(modifier, group, "Material", height_mat)
                obj.data.materials.append(height_mat)
                collection.objects.link(obj)
                objects.append(obj)
                return obj

            if merged and done:
                raised = np.concatenate([np.tile(stand(entry), (len(points), 1))
                                         for entry, points in zip(done, all_points)]) if all_points else 0.0
                obj = add_cloud(f"{name} buildings", cloud_mesh(builder, f"{name} buildings", stacked + raised,
                                                                stacked[:, 2]), (0.0, 0.0, 0.0))
                index = np.concatenate([np.full(len(p), i, np.int32) for i, p in enumerate(all_points)])
                attribute = obj.data.attributes.new("building", "INT", "POINT")
                attribute.data.foreach_set("value", index)
                obj["aim2pc_building_ids"] = json.dumps([entry["id"] for entry in done])
            else:
                for entry, points in zip(done, all_points):
                    # Beside its solid, a building's cloud is "<id> cloud"; alone it is the building.
                    label = f"{entry['id']} cloud" if both else entry["id"]
                    obj = add_cloud(label, building_cloud(builder, placement, label, entry, points),
                                    placement.location(entry))
                    building_properties(obj, entry)
        collection["aim2pc_manifest"] = os.path.join(directory, "manifest.json")
        scene.collection.children.link(collection)
        lit = light_the_scene(builder, scene, collection, photo_sun(manifest.get("sun")))
        # Georeferenced as BlenderGIS reads it (a block without a CRS in a scene without one: not); the
        # keys are checked before any is set, so a failure here leaves them as they were.
        crs = manifest["crs"] or read_georeference(scene).crs
        if crs is not None:
            write_georeference(scene, crs, origin)
    except BaseException:
        builder.discard()
        raise
    show_photo_colours(scene, lit)
    return {"collection": collection, "plane": plane, "buildings": objects}


def refresh_buildings(scene, collection, manifest: dict, clouds: dict, solids: dict, keep: set,
                      at_altitude: bool) -> dict:
    """The block's building objects read again (``manifest``, ``clouds`` and ``solids`` as ``build_block``
    takes them), but those whose ids are in ``keep`` (the user's): each gets its new mesh, place and
    properties; objects, names, modifiers and materials stay. Every mesh is built before any object changes, so
    a failure leaves the scene as it was. Returns {"updated": ids, "unchanged": ids the batch did not redo}."""
    placement = Placement(scene, manifest, at_altitude)
    entries = {entry["id"]: entry for entry in manifest["buildings"] if entry["status"] == "done"}
    builder = Builder()
    changes = []
    try:
        for obj in collection.objects:
            building = obj.get("aim2pc_id")
            entry = entries.get(building)
            if building is None or building in keep or entry is None:
                continue
            if obj.modifiers.get("AIM2PC Points") is not None and building in clouds:
                mesh = building_cloud(builder, placement, obj.data.name, entry, clouds[building])
                for material in obj.data.materials:
                    mesh.materials.append(material)
                changes.append((obj, mesh, entry, None))
            elif len(obj.data.polygons) and building in solids:
                changes.append((obj, building_solid(builder, placement, entry, solids[building],
                                                    list(obj.data.materials)), entry, solids[building]))
    except BaseException:
        builder.discard()
        raise
    for obj in collection.objects:
        if obj.get("aim2pc_sun") is not None:  # the block's own sun: the one the buildings calibrated
            aim_sun(obj, photo_sun(manifest.get("sun")))
    for obj, mesh, entry, solid in changes:
        old = obj.data
        obj.data = mesh
        obj.location = placement.location(entry)
        building_properties(obj, entry, solid)
        if old.users == 0:
            bpy.data.meshes.remove(old)
    updated = sorted({entry["id"] for _, _, entry, _ in changes})
    others = {obj.get("aim2pc_id") for obj in collection.objects} - keep - set(updated) - {None}
    return {"updated": updated, "unchanged": sorted(others)}
