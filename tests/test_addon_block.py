"""Import City Block through the installed extension and the real bpy module (no mocks).

As in test_addon_extension.py, the extension zip is built with Blender's own
builder and installed in a temporary user folder by a subprocess (this file
run as a script), which imports a small synthetic block and reports JSON.
"""
from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from test_addon_extension import MODULE, REPO, build_extension

pytestmark = [pytest.mark.blender, pytest.mark.slow]  # builds, installs and drives the extension

POINTS = 800


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> dict:
    work = tmp_path_factory.mktemp("block_addon")
    extension = build_extension(work / "aim2pc.zip")
    sys.path.insert(0, str(REPO / "examples"))
    from make_block import make_block

    block = make_block(work / "block", count=4)
    (work / "user").mkdir()
    out = work / "report.json"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(work / "user"), PYTHONPATH="")
    done = subprocess.run([sys.executable, __file__, str(extension), block["tif"], block["geojson"], str(work),
                           str(out)], cwd=str(work), env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0 and out.is_file(), done.stdout[-4000:] + done.stderr[-4000:]
    return json.loads(out.read_text())


def test_the_block_is_georeferenced_as_blendergis_reads_it(report):
    imported = report["imported"]
    assert imported["result"] == ["FINISHED"], imported
    assert imported["srid"] == "EPSG:32633"
    assert imported["crs"] == pytest.approx(imported["manifest_origin"])


def test_buildings_stand_where_the_manifest_says(report):
    imported = report["imported"]
    assert sorted(imported["objects"]) == ["H0000", "H0001", "H0002", "H0003"]
    for name, placed in imported["objects"].items():
        assert placed["location"] == pytest.approx(placed["expected"], abs=1e-3), name
        assert placed["points"] == POINTS
        # The scene's origin is the block's, so world coordinates are the batch's PLY as written.
        assert placed["world_error"] < 1e-3, name
        assert placed["top"] == pytest.approx(placed["top_height"], rel=0.02), name
    plane = imported["plane"]
    assert plane["bounds"] == pytest.approx(plane["expected"], abs=1e-3)


def test_the_import_is_one_undo_step(report):
    assert report["imported"]["undo"] == {"removed": True, "keys_gone": True, "restored": True}


def test_merged_block_is_one_object_in_the_same_place(report):
    merged = report["merged"]
    assert merged["result"] == ["FINISHED"]
    assert merged["objects"] == 1 and merged["points"] == 4 * POINTS
    assert merged["building_attribute"] and merged["same_points_as_separate"] < 1e-3


def test_cancelled_and_failed_imports_leave_the_scene_as_it_was(report):
    assert report["cancelled"]["unchanged"] and report["cancelled"]["status"][0] == "WARNING"
    assert report["failed"]["unchanged"] and report["failed"]["status"][0] == "ERROR"
    assert "not found" in report["failed"]["status"][1]
    assert report["far"]["unchanged"] and "no footprint" in report["far"]["status"][1]
    assert report["foreign_crs"]["unchanged"] and "EPSG:25832" in report["foreign_crs"]["status"][1]


def test_a_second_import_with_another_checkpoint_uses_that_checkpoint(report):
    second = report["two_checkpoints"]
    assert second["returned"] == [["FINISHED"], ["FINISHED"]]
    assert second["difference"] > 1e-3


def test_the_panel_imports_textured_lod2_solids_standing_on_their_footprints(report):
    lod2 = report["lod2"]
    assert lod2["returned"] == ["FINISHED"], lod2["status"]
    assert sorted(lod2["solids"]) == ["H0000", "H0001", "H0002", "H0003"]  # named by footprint id, no clouds
    # An unsaved file: the batch wrote into the extension's user folder, and the status line says where.
    assert os.path.join(".user", "user_default", "aim2pc", "aim2pc_block") in lod2["directory"]
    assert lod2["directory"] in lod2["status"][1]
    for name, solid in lod2["solids"].items():
        assert solid["materials"][2].endswith("roof") and solid["texture"] is not None, name
        assert os.path.samefile(bpy_path(solid["texture"], lod2["directory"]), lod2["orthophoto"]), name
        assert 0.0 <= solid["uv"][0] and solid["uv"][1] <= 1.0, name
        assert solid["min_z"] == pytest.approx(0.0, abs=1e-6), name
        assert solid["top"] == pytest.approx(solid["top_height"], rel=0.05), name
        # The ground face is the footprint, within a pixel and a half of outline simplification.
        assert solid["bounds_error"] < 1.5 * lod2["gsd"], name
        assert solid["source"] in ("user", "attributes", "neighbours", "default") and solid["has_warnings"], name


def test_an_import_into_an_empty_scene_brings_one_sun_the_photos_where_known(report):
    lights = report["lights"]
    unknown, known = lights["unknown"], lights["known"]
    assert known["returned"] == ["FINISHED"]
    # Not known (no sun given, the default heights): one soft sun straight down.
    assert unknown["sun"] == {"azimuth_deg": None, "elevation_deg": None}
    assert [(lamp["type"], lamp["kind"]) for lamp in unknown["lamps"]] == [("SUN", "overhead")]
    assert unknown["lamps"][0]["shines"] == pytest.approx([0.0, 0.0, -1.0], abs=1e-6)
    # Known: the one sun shines from the manifest's azimuth (clockwise from north, +y) and elevation.
    assert known["sun"] == {"azimuth_deg": 124.0, "elevation_deg": 48.0}
    assert [(lamp["type"], lamp["kind"]) for lamp in known["lamps"]] == [("SUN", "photo")]
    a, e = np.radians(124.0), np.radians(48.0)
    assert known["lamps"][0]["shines"] == pytest.approx([-np.sin(a) * np.cos(e), -np.cos(a) * np.cos(e), -np.sin(e)],
                                                         abs=1e-6)
    for scene in (unknown, known):  # the add-on's own sky draws no second sun; the photo keeps its colours
        assert scene["sun_discs"] == [False] and scene["view_transform"] == "Standard"
    # The startup scene has its own lamp and world: no sun added, its colour management kept.
    startup = lights["startup"]
    assert [lamp["name"] for lamp in startup["lamps"]] == ["Light"] and startup["sun_discs"] == []
    assert startup["view_transform"] == "AgX"


def test_set_building_heights_moves_walls_and_roof_onto_the_new_heights(report):
    moved = report["set_heights"]
    assert "Select a building" in moved["not_a_building"][0], moved["not_a_building"]
    assert moved["refused"][0].startswith("raised:") and "below the eave" in moved["refused"][0], moved
    assert moved["refused_unchanged"]
    assert moved["returned"] == ["FINISHED"]
    flat = moved["old_top"] <= moved["old_eave"]
    assert moved["eave"] == pytest.approx(4.0) and moved["top_height"] == pytest.approx(4.0 if flat else 12.0)
    # Each vertex moved on an affine map: a wall's base..eave onto base..4 m, a roof face's eave..top onto
    # 4..12 m (a roof vertex below the eave too, so the face stays planar).
    old_z, new_z, base = np.array(moved["old_z"]), np.array(moved["z"]), moved["old_bottom"]
    on_roof = np.isin(np.arange(len(old_z)), moved["on_roof"])
    rise = moved["old_top"] - moved["old_eave"]
    expected = np.where(on_roof, 4.0 + (old_z - moved["old_eave"]) * ((12.0 - 4.0) / rise if not flat else 0.0),
                        base + (old_z - base) * (4.0 - base) / (moved["old_eave"] - base))
    assert np.abs(new_z - expected).max() < 1e-3
    assert new_z.min() == pytest.approx(base, abs=1e-5)  # the walls still start at the base
    # An affine map keeps a plane a plane: a roof face's distance from its plane grows with the stretch of
    # its heights at most (a face mixing the wall's and the roof's maps would be off by metres)
    stretch = max(1.0, (12.0 - 4.0) / rise) if not flat else 1.0
    assert moved["roof_offplane"] <= stretch * moved["old_roof_offplane"] + 1e-4
    assert moved["source"] == "user" and not moved["sigma_kept"]
    assert moved["undone"] and moved["block_kept"]  # one undo: the heights back, the block still there


def bpy_path(path: str, directory: str) -> str:
    """An image's file path as Blender keeps it (absolute here: the batch's folder is absolute)."""
    return path if os.path.isabs(path) else os.path.join(directory, path)


def driver(zip_path, tif, geojson, work, out) -> int:  # noqa: C901 - one linear script of scenarios
    import bpy
    import numpy as np
    from mathutils import Vector

    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    addon = importlib.import_module(f"{MODULE}.aim2pc_addon")
    jobs = addon.common.jobs
    bpy.ops.ed.undo_push(message="driver start")
    result: dict = {}

    def snapshot():
        scene = bpy.context.scene
        data = {name: sorted(item.name for item in getattr(bpy.data, name))
                for name in ("objects", "meshes", "materials", "node_groups", "images", "collections")}
        data["keys"] = {key: scene.get(key) for key in ("SRID", "crs x", "crs y")}
        return data

    def status():
        return [jobs.status.level, jobs.status.text]

    def call(footprints=geojson, geometry="CLOUD", **kwargs):
        try:
            return sorted(bpy.ops.aim2pc.import_block("EXEC_DEFAULT", True, image=tif, footprints=footprints,
                                                      points=POINTS, geometry=geometry, **kwargs))
        except RuntimeError as error:  # an ERROR report raises in scripts
            return [f"raised: {error}"]

    # A missing footprints file (the operator sees it) and footprints nowhere near the image (the engine
    # does, on the worker's path): reported, nothing changes.
    before = snapshot()
    returned = call(footprints=str(Path(work) / "nope.geojson"), directory=str(Path(work) / "out_missing"))
    result["failed"] = {"returned": returned, "status": status(), "unchanged": snapshot() == before}
    far = Path(work) / "far.geojson"
    far.write_text(json.dumps({"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {},
                               "geometry": {"type": "Polygon", "coordinates": [[[2, 40], [2.001, 40], [2.001, 40.001],
                                                                                [2, 40]]]}}]}))
    returned = call(footprints=str(far), directory=str(Path(work) / "out_far"))
    result["far"] = {"returned": returned, "status": status(), "unchanged": snapshot() == before}

    # Cancelled from the progress listener after the first batch.
    def cancel_soon(job):
        if job.step >= 1:
            jobs.cancel()

    jobs.listeners.append(cancel_soon)
    before = snapshot()
    returned = call(directory=str(Path(work) / "out_cancel"))
    jobs.listeners.remove(cancel_soon)
    result["cancelled"] = {"returned": returned, "status": status(), "unchanged": snapshot() == before}

    # The import, synchronously as under --background.
    directory = str(Path(work) / "out")
    returned = call(directory=directory)
    manifest = json.loads((Path(directory) / "manifest.json").read_text())
    scene = bpy.context.scene
    imported = {"result": returned, "status": status(), "srid": scene.get("SRID"),
                "crs": [scene.get("crs x"), scene.get("crs y")], "manifest_origin": manifest["origin"]}
    collection = next(c for c in bpy.data.collections if c.name.startswith("Block"))
    origin = np.array(manifest["origin"])
    read_ply = importlib.import_module(f"{MODULE}.engine.core.files").read_ply
    objects = {}
    for entry in manifest["buildings"]:
        obj = collection.objects[entry["id"]]
        world = np.array([tuple(obj.matrix_world @ v.co) for v in obj.data.vertices])
        objects[entry["id"]] = {"location": list(obj.location), "points": len(world),
                                "expected": [entry["centroid"][0] - origin[0], entry["centroid"][1] - origin[1], 0.0],
                                "world_error": float(np.abs(world - read_ply(Path(directory) / entry["ply"])[0]).max()),
                                "centroid": entry["centroid"], "top": float(world[:, 2].max()),
                                "top_height": entry["top_height"]}
    imported["objects"] = objects
    plane = next(o for o in collection.objects if o.name.endswith("orthophoto"))
    corners = np.array([tuple(plane.matrix_world @ v.co) for v in plane.data.vertices])
    left, bottom, right, top = manifest["orthophoto"]["bounds"]
    imported["plane"] = {"bounds": [*corners.min(0)[:2].tolist(), *corners.max(0)[:2].tolist()],
                         "expected": [left - origin[0], bottom - origin[1], right - origin[0], top - origin[1]]}
    separate = np.concatenate([np.array([tuple(o.matrix_world @ v.co) for v in o.data.vertices])
                               for o in sorted(collection.objects, key=lambda o: o.name) if o.type == "MESH"
                               and o != plane])
    name = collection.name
    removed = keys_gone = restored = False
    bpy.ops.ed.undo()
    removed = name not in bpy.data.collections
    keys_gone = "SRID" not in bpy.context.scene
    bpy.ops.ed.redo()
    restored = name in bpy.data.collections and bpy.context.scene.get("SRID") == "EPSG:32633"
    imported["undo"] = {"removed": removed, "keys_gone": keys_gone, "restored": restored}
    result["imported"] = imported

    # Merged: the same block again (resumed from the folder) as one object.
    returned = call(directory=directory, merge="MERGED")
    merged_collection = sorted((c for c in bpy.data.collections if c.name.startswith("Block")), key=lambda c: c.name)[-1]
    meshes = [o for o in merged_collection.objects if not o.name.endswith("orthophoto")]
    points = np.array([tuple(meshes[0].matrix_world @ v.co) for v in meshes[0].data.vertices])
    result["merged"] = {"result": returned, "objects": len(meshes), "points": len(points),
                        "building_attribute": "building" in meshes[0].data.attributes,
                        "same_points_as_separate": float(np.abs(np.sort(points, axis=0)
                                                                - np.sort(separate, axis=0)).max())}

    # Two imports in one session with different checkpoints: each runs its own model (the engine once kept
    # the first in module globals). The second checkpoint is the bundled one with its weights moved.
    import torch

    checkpoints = importlib.import_module(f"{MODULE}.engine.nets.checkpoints")
    model, payload = checkpoints.load_model()
    with torch.no_grad():
        for parameter in model.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter))
    moved = str(Path(work) / "moved.pt")
    checkpoints.save_checkpoint(moved, model, importlib.import_module(f"{MODULE}.engine.nets.config")
                                .ModelConfig.from_dict(payload["config"]))
    clouds, returned = [], []
    for checkpoint, folder in (("", "out_bundled"), (moved, "out_moved")):
        returned.append(call(directory=str(Path(work) / folder), limit=1, checkpoint=checkpoint))
        entry = json.loads((Path(work) / folder / "manifest.json").read_text())["buildings"][0]
        clouds.append(read_ply(Path(work) / folder / entry["ply"])[0])
    result["two_checkpoints"] = {"returned": returned, "difference": float(np.abs(clouds[0] - clouds[1]).max())}

    # The panel's defaults (LoD2 solids, an output folder that works in this unsaved file), as its button
    # passes them, into a fresh scene.
    lod2_scene = bpy.data.scenes.new("LoD2")
    panel = importlib.import_module(f"{MODULE}.aim2pc_addon.block.panel")
    settings = lod2_scene.aim2pc_block
    settings.image, settings.footprints, settings.points = tif, geojson, POINTS
    started = time.monotonic()
    with bpy.context.temp_override(scene=lod2_scene):
        returned = sorted(bpy.ops.aim2pc.import_block("EXEC_DEFAULT", True, **{name: getattr(settings, name)
                                                                                 for name in panel.FIELDS}))
    seconds = time.monotonic() - started
    collection = next(c for c in lod2_scene.collection.children if c.name.startswith("Block"))
    manifest_path = collection["aim2pc_manifest"]
    manifest = json.loads(Path(manifest_path).read_text())
    from pyproj import Transformer
    from shapely.geometry import shape
    from shapely.ops import transform as reproject

    to_crs = Transformer.from_crs("EPSG:4326", "EPSG:32633", always_xy=True).transform
    footprints = {f"H{number:04d}": reproject(to_crs, shape(feature["geometry"]))
                  for number, feature in enumerate(json.loads(Path(geojson).read_text())["features"])}
    origin = np.array([lod2_scene["crs x"], lod2_scene["crs y"]])
    solids = {}
    for obj in collection.objects:
        if obj.type != "MESH" or obj.name.endswith("orthophoto"):
            continue
        mesh = obj.data
        roof = mesh.materials[2]
        texture = next((n for n in roof.node_tree.nodes if n.bl_idname == "ShaderNodeTexImage"), None)
        uv = np.array([d.uv[:] for d in mesh.uv_layers["UVMap"].data])
        world = np.array([tuple(obj.matrix_world @ v.co) for v in mesh.vertices])
        ground = np.array([tuple(obj.matrix_world @ mesh.vertices[i].co) for p in mesh.polygons
                           if p.material_index == 0 for i in p.vertices])
        footprint = footprints[obj["aim2pc_id"]]  # the name is the id, .001 where an earlier block took it
        low, high = np.array(footprint.bounds[:2]) - origin, np.array(footprint.bounds[2:]) - origin
        solids[obj["aim2pc_id"]] = {
            "texture": texture.image.filepath if texture and texture.image else None,
            "uv": [float(uv.min()), float(uv.max())], "min_z": float(world[:, 2].min()),
            "top": float(world[:, 2].max()), "top_height": obj["aim2pc_top_height"],
            "source": obj["aim2pc_height_source"], "has_warnings": "aim2pc_warnings" in obj,
            "bounds_error": float(max(np.abs(ground[:, :2].min(0) - low).max(), np.abs(ground[:, :2].max(0) - high)
                                      .max())),
            "materials": [m.name for m in mesh.materials]}
    result["lod2"] = {"returned": returned, "seconds": seconds, "solids": solids, "status": status(),
                      "directory": str(Path(manifest_path).parent), "gsd": manifest["gsd"],
                      "orthophoto": str(Path(manifest_path).parent / manifest["orthophoto"]["file"])}

    def lights(scene, manifest: dict) -> dict:
        """The scene's lamps, its sky's sun disc and view transform, and the manifest's sun."""
        return {"lamps": [{"type": obj.data.type, "name": obj.name, "kind": obj.get("aim2pc_sun"),
                           "shines": list(obj.rotation_euler.to_matrix() @ Vector((0.0, 0.0, -1.0)))}
                          for obj in scene.objects if obj.type == "LIGHT"],
                "sun_discs": [node.sun_disc for node in scene.world.node_tree.nodes
                              if node.bl_idname == "ShaderNodeTexSky"] if scene.world else None,
                "view_transform": scene.view_settings.view_transform,
                "sun": {key: manifest["sun"].get(key) for key in ("azimuth_deg", "elevation_deg")}}

    # The lights of the imports into empty scenes: the panel's (no sun given, none known) above, and one
    # with the photo's sun given; and of the first import, into the startup scene with its own lamp.
    result["lights"] = {"unknown": lights(lod2_scene, manifest)}
    sunny_scene = bpy.data.scenes.new("Sunny")
    with bpy.context.temp_override(scene=sunny_scene):
        sunny = sorted(bpy.ops.aim2pc.import_block("EXEC_DEFAULT", True, image=tif, footprints=geojson,
                                                   points=POINTS, limit=1, sun_elevation=48.0, sun_azimuth=124.0,
                                                   directory=str(Path(work) / "out_sunny")))
    result["lights"]["known"] = {"returned": sunny, **lights(sunny_scene, json.loads(
        (Path(work) / "out_sunny" / "manifest.json").read_text()))}
    result["lights"]["startup"] = lights(bpy.data.scenes["Scene"], {"sun": {}})

    # Set Building Heights on one solid (its panel's button, with the dialog's values): refused heights
    # change nothing; then walls and roof move onto the new eave and top, the source becomes "user", and
    # one undo puts the mesh and its heights back (after imports into two other scenes since).
    target = next(obj for obj in collection.objects if obj.get("aim2pc_id") == "H0001")

    def vertex_z():
        return np.array([v.co.z for v in target.data.vertices])

    def roof_offplane():
        mesh = target.data
        worst = 0.0
        for polygon in (p for p in mesh.polygons if p.material_index == 2):
            corners = np.array([tuple(mesh.vertices[i].co) for i in polygon.vertices])
            centred = corners - corners.mean(0)
            worst = max(worst, float(np.linalg.svd(centred)[1][-1]) if len(corners) > 3 else 0.0)
        return worst

    old = {"z": vertex_z(), "eave": target["aim2pc_eave_height"], "top": target["aim2pc_top_height"],
           "roof_offplane": roof_offplane()}
    photo_plane = next(obj for obj in collection.objects if obj.name.endswith("orthophoto"))
    with bpy.context.temp_override(scene=lod2_scene, active_object=photo_plane, selected_objects=[photo_plane]):
        try:
            not_a_building = sorted(bpy.ops.aim2pc.set_heights("EXEC_DEFAULT", eave_height=4.0, top_height=9.0))
        except RuntimeError as error:
            not_a_building = [str(error)]
    with bpy.context.temp_override(scene=lod2_scene, active_object=target, selected_objects=[target]):
        try:
            refused = sorted(bpy.ops.aim2pc.set_heights("EXEC_DEFAULT", eave_height=5.0, top_height=4.0))
        except RuntimeError as error:
            refused = [f"raised: {error}"]
        unchanged = bool(np.array_equal(vertex_z(), old["z"])) and target["aim2pc_eave_height"] == old["eave"]
        # As docs/addon.md's script calls it: undo=True pushes the step, as the panel's button does.
        returned = sorted(bpy.ops.aim2pc.set_heights("EXEC_DEFAULT", True, eave_height=4.0, top_height=12.0))
    moved = vertex_z()
    heights_set = {"not_a_building": not_a_building, "refused": refused, "refused_unchanged": unchanged, "returned": returned,
                   "old_eave": old["eave"], "old_top": old["top"],
                   "z": moved.tolist(), "old_z": old["z"].tolist(), "old_bottom": float(old["z"].min()),
                   "on_roof": sorted({i for p in target.data.polygons if p.material_index == 2 for i in p.vertices}),
                   "eave": target["aim2pc_eave_height"], "top_height": target["aim2pc_top_height"],
                   "source": target["aim2pc_height_source"], "sigma_kept": "aim2pc_eave_sigma" in target,
                   "roof_offplane": roof_offplane(), "old_roof_offplane": old["roof_offplane"]}
    target_name, collection_name = target.name, collection.name
    bpy.ops.ed.undo()  # the Python references die with the undo: found again by name
    target = bpy.data.objects[target_name]
    heights_set["undone"] = bool(np.allclose(vertex_z(), old["z"])) and target["aim2pc_eave_height"] == old["eave"]
    heights_set["block_kept"] = collection_name in bpy.data.collections and \
        target.name in bpy.data.collections[collection_name].objects
    result["set_heights"] = heights_set

    # A scene georeferenced in another CRS refuses the block and stays as it was.
    bpy.context.scene["SRID"] = "EPSG:25832"
    before = snapshot()
    returned = call(directory=directory)
    result["foreign_crs"] = {"returned": returned, "status": status(), "unchanged": snapshot() == before}
    Path(out).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    started = time.monotonic()
    sys.exit(driver(*sys.argv[1:6]))
