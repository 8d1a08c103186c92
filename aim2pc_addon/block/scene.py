"""A city block built into the scene: one collection, the orthophoto plane, the buildings (one object each or
one merged), the height material, and the scene's georeference (``common.georef``).

Every object stands at its CRS coordinates minus the scene's origin. A scene that already has an origin
in the same CRS keeps it; one in another CRS is refused.
"""
from __future__ import annotations

import json
import os

import bpy
import numpy as np

from ..common.georef import read_georeference, same_crs, write_georeference
from ..common.scene import (Builder, cloud_mesh, ground_plane, height_material, load_image, photo_material,
                            point_radius, points_node_group, set_modifier_input, unique_name)

MERGE_ABOVE = 300  # buildings: above this, one merged object keeps the viewport fast


def scene_origin(scene, manifest: dict) -> tuple:
    """The scene's georeferenced origin for this block (its own, if it has one in the block's CRS)."""
    current = read_georeference(scene)
    if current.crs is not None and manifest["crs"] is not None and not same_crs(current.crs, manifest["crs"]):
        raise ValueError(f"the scene is georeferenced in {current.crs} but the block is in {manifest['crs']}: "
                         f"import it into another scene")
    if current.crs is not None and current.origin is not None:
        return current.origin
    return tuple(float(v) for v in manifest["origin"])


def build_block(scene, manifest: dict, clouds: dict, directory: str, merge: str = "AUTO") -> dict:
    """One collection: orthophoto plane, buildings (separate or merged), the height material; georeference keys.
    Everything or nothing: on failure what was made is removed and the scene's keys are untouched."""
    builder = Builder()
    name = unique_name(f"Block {os.path.splitext(os.path.basename(manifest['image']))[0]}")
    origin = scene_origin(scene, manifest)
    shift = np.array(manifest["origin"], dtype=np.float64) - origin  # block frame -> scene frame
    done = [entry for entry in manifest["buildings"] if entry["status"] == "done"]
    merged = merge == "MERGED" or (merge == "AUTO" and len(done) > MERGE_ABOVE)
    try:
        collection = builder.keep(bpy.data.collections.new(name))
        photo_path = os.path.join(directory, manifest["orthophoto"]["file"])
        image = load_image(builder, photo_path)
        left, bottom, right, top = manifest["orthophoto"]["bounds"]
        plane_material = photo_material(builder, f"{name} orthophoto", image)
        plane = builder.keep(bpy.data.objects.new(f"{name} orthophoto", ground_plane(
            builder, f"{name} orthophoto", right - left, top - bottom, plane_material)))
        plane.location = (left - origin[0], top - origin[1], 0.0)
        collection.objects.link(plane)

        all_points = [clouds[entry["id"]] for entry in done]
        stacked = np.concatenate(all_points) if all_points else np.zeros((0, 3))
        high = max([entry["top_height"] for entry in done], default=1.0)
        height_mat = height_material(builder, f"{name} height", 0.0, high)
        radius = point_radius(all_points[0]) if all_points else 0.1
        group = points_node_group(builder, f"{name} points", radius)
        objects = []

        def add_cloud(label: str, points: np.ndarray, location) -> object:
            mesh = cloud_mesh(builder, label, points - np.asarray(location))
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
            obj = add_cloud(f"{name} buildings", stacked + [*shift, 0.0], (0.0, 0.0, 0.0))
            index = np.concatenate([np.full(len(p), i, np.int32) for i, p in enumerate(all_points)])
            attribute = obj.data.attributes.new("building", "INT", "POINT")
            attribute.data.foreach_set("value", index)
            obj["aim2pc_building_ids"] = json.dumps([entry["id"] for entry in done])
        else:
            for entry, points in zip(done, all_points):
                location = (entry["centroid"][0] - origin[0], entry["centroid"][1] - origin[1], 0.0)
                obj = add_cloud(entry["id"], points + [*shift, 0.0], location)
                obj["aim2pc_eave_height"] = float(entry["eave_height"])
                obj["aim2pc_top_height"] = float(entry["top_height"])
                obj["aim2pc_centroid"] = [float(v) for v in entry["centroid"]]
        collection["aim2pc_manifest"] = os.path.join(directory, "manifest.json")
        scene.collection.children.link(collection)
        # Georeferenced as BlenderGIS reads it (a block without a CRS in a scene without one: not); the
        # keys are checked before any is set, so a failure here leaves them as they were.
        crs = manifest["crs"] or read_georeference(scene).crs
        if crs is not None:
            write_georeference(scene, crs, origin)
    except BaseException:
        builder.discard()
        raise
    return {"collection": collection, "plane": plane, "buildings": objects}
