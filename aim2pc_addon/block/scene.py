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

from ..common.georef import read_georeference, same_crs, write_georeference
from ..common.scene import (Builder, cloud_mesh, ground_plane, height_material, light_the_scene, load_image,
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
    for key in ("eave_sigma", "top_sigma"):  # the shadow's uncertainty, metres
        if entry.get(key) is not None:
            obj[f"aim2pc_{key}"] = float(entry[key])
    if entry.get("height_reason"):  # why the image gave no heights
        obj["aim2pc_height_reason"] = entry["height_reason"]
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


def build_block(scene, manifest: dict, clouds: dict, directory: str, merge: str = "AUTO", solids: dict | None = None
                ) -> dict:
    """One collection: orthophoto plane, the buildings' solids (``solids``: id -> BuildingSolid in the block
    frame) and/or clouds (``clouds``: id -> points), separate or joined; georeference keys.
    Everything or nothing: on failure what was made is removed and the scene's keys are untouched."""
    solids = solids or {}
    builder = Builder()
    name = unique_name(f"Block {os.path.splitext(os.path.basename(manifest['image']))[0]}")
    origin = scene_origin(scene, manifest)
    shift = np.array(manifest["origin"], dtype=np.float64) - origin  # block frame -> scene frame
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
        plane.location = (left - origin[0], top - origin[1], 0.0)
        collection.objects.link(plane)
        objects = []

        def place(entry) -> tuple:
            return entry["centroid"][0] - origin[0], entry["centroid"][1] - origin[1], 0.0

        if solids:
            materials = solid_materials(builder, name, image)
            photo_frame = (left - origin[0], bottom - origin[1], right - left, top - bottom)  # scene frame
            built = [entry for entry in done if entry["id"] in solids]
            if merged and built:
                mesh = solid_mesh(builder, f"{name} solids", [(solids[e["id"]], shift) for e in built], materials,
                                  photo_frame)
                obj = builder.keep(bpy.data.objects.new(f"{name} solids", mesh))
                obj["aim2pc_building_ids"] = json.dumps([entry["id"] for entry in built])
                collection.objects.link(obj)
                objects.append(obj)
            else:
                for entry in built:
                    location = place(entry)
                    local = (shift[0] - location[0], shift[1] - location[1])
                    obj = builder.keep(bpy.data.objects.new(entry["id"], solid_mesh(
                        builder, entry["id"], [(solids[entry["id"]], local)], materials, photo_frame, location)))
                    obj.location = location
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
                    # Beside its solid, a building's cloud is "<id> cloud"; alone it is the building.
                    obj = add_cloud(f"{entry['id']} cloud" if both else entry["id"], points + [*shift, 0.0],
                                    place(entry))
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
