""""Mesh the Result" in Blender (real bpy): the LoD2 solid by default, the volume mesh as the option.

Like tests/test_addon_extension.py (whose zip fixture and driver runner this
reuses), a subprocess installs the built extension into a temporary user
folder, runs Reconstruct on the bundled example's photo and mask as a button
press would and writes what it found as JSON.
"""
from __future__ import annotations

import importlib
import json
import sys
from pathlib import Path

import pytest

from test_addon_extension import (MODULE, POINTS, REPO, driver_arguments, extension_zip,  # noqa: F401 (a fixture)
                                  run_driver)

pytestmark = [pytest.mark.blender, pytest.mark.slow]  # builds, installs and drives the extension

# The bundled example, not test_addon_extension's drawn house: how many roof planes the roof network reads
# in a flat-coloured drawing with two painted ridge lines is its guess on an image unlike any photo (13 to 16
# planes, 344 to 1,010 triangles with the last two shipped networks), where on the example photo both read 7.
EXAMPLE_IMAGE, EXAMPLE_MASK = REPO / "examples" / "l_house.jpg", REPO / "examples" / "l_house_mask.png"


@pytest.fixture(scope="module")
def mesh_scenario(extension_zip, tmp_path_factory) -> dict:  # noqa: F811
    return run_driver(__file__, extension_zip, tmp_path_factory.mktemp("mesh_scenario"))


def test_the_solid_is_one_object_with_ground_wall_and_roof_materials(mesh_scenario):
    solid = mesh_scenario["solid"]
    assert solid["result"] == ["FINISHED"]
    assert sorted(solid["roles"]) == ["camera", "cloud", "mask", "mesh", "photo"]
    assert solid["materials"] == ["l_house mesh ground", "l_house mesh wall", "l_house mesh roof"]
    assert solid["kinds_used"] == [0, 1, 2]  # every slot holds faces
    assert solid["roof_texture"] == "l_house.jpg"  # the photo is the roof's texture, seen from above
    assert 0.0 <= solid["uv_range"][0] and solid["uv_range"][1] <= 1.0
    assert solid["roof_uv_error"] < 1e-4
    assert solid["camera_untouched"]  # Set Up Camera and Render is off by default
    assert solid["modifiers"] == []  # real geometry, not a node setup
    assert solid["closed"] and solid["normals_outward"]
    assert solid["ground_z"] == pytest.approx(0.0, abs=1e-6)
    assert solid["walls_vertical"]
    assert solid["roof_planes"] >= 1 and solid["polygons"] <= 100


def test_the_solid_is_one_undo_step_with_the_rest(mesh_scenario):
    undo = mesh_scenario["solid"]["undo"]
    assert undo == {"removed": True, "materials_removed": True, "restored": True, "mesh_restored": True}


def test_set_building_heights_moves_the_solid_and_its_cloud(mesh_scenario):
    moved = mesh_scenario["set_heights"]
    for key, (on_solid, on_cloud) in moved["carried"].items():
        assert on_solid is not None and on_solid == on_cloud, key  # True Size: heights in metres on both
    assert moved["cloud_top_before"] == pytest.approx(moved["carried"]["aim2pc_top_height"][1], abs=1e-3)
    assert moved["returned"] == ["FINISHED"]
    assert moved["sources"] == ["user", "user"] and moved["tops"] == [pytest.approx(7.0)] * 2
    assert moved["cloud_top"] == pytest.approx(7.0, abs=1e-3)  # the cloud's top point is the top height
    assert moved["cloud_height_attribute_top"] == pytest.approx(7.0, abs=1e-3)  # the height colours follow
    assert 5.0 < moved["mesh_top"] < 9.0


def test_the_volume_mesher_stays_an_option(mesh_scenario):
    volume = mesh_scenario["volume"]
    assert volume["result"] == ["FINISHED"]
    assert volume["modifiers"] == ["AIM2PC Surface"] and volume["evaluated_polygons"] > 0


# ----------------------------------------------------------------------------------------------
# The driver, run by the fixture in a fresh Python that imports bpy after BLENDER_USER_RESOURCES is set.

def driver(argv) -> int:
    args, _ = driver_arguments(argv)

    import bpy
    import bmesh  # only importable once bpy is
    import numpy as np

    bpy.ops.extensions.package_install_files(filepath=args.zip, repo="user_default", enable_on_install=True)
    importlib.import_module(f"{MODULE}.aim2pc_addon")
    bpy.ops.ed.undo_push(message="driver start")
    report = {}

    def configure(method):
        settings = bpy.context.scene.aim2pc
        settings.image, settings.mask, settings.checkpoint = str(EXAMPLE_IMAGE), str(EXAMPLE_MASK), ""
        settings.points, settings.steps, settings.seed = POINTS, -1, 0  # -1: the bundled model's own steps
        settings.make_mesh, settings.mesh_method = True, method

    def press():
        try:
            return sorted(bpy.ops.aim2pc.reconstruct("EXEC_DEFAULT", True))
        except RuntimeError as error:
            return [str(error)]

    configure("SOLID")
    assert bpy.context.scene.aim2pc.mesh_method == "SOLID"
    scene = bpy.context.scene
    camera_before = (scene.camera.name if scene.camera else None, scene.render.resolution_x,
                     scene.render.resolution_y)
    returned = press()
    camera_after = (scene.camera.name if scene.camera else None, scene.render.resolution_x, scene.render.resolution_y)
    collection = bpy.data.collections["l_house"]
    objects = {o.name[len(collection.name) + 1:]: o for o in collection.objects}
    mesh_object = objects["mesh"]
    mesh = mesh_object.data
    kinds = sorted({p.material_index for p in mesh.polygons})
    roof = mesh.materials[2]
    bm = bmesh.new()
    bm.from_mesh(mesh)
    closed = all(edge.is_manifold for edge in bm.edges) and all(
        edge.is_contiguous for edge in bm.edges)  # contiguous: neighbouring faces turn the same way
    volume = bm.calc_volume(signed=True)
    ground_z = max(abs(v.co.z) for f in bm.faces if f.material_index == 0 for v in f.verts)
    walls_vertical = all(abs(f.normal.z) < 1e-5 for f in bm.faces if f.material_index == 1)
    bm.free()
    texture = next(n for n in roof.node_tree.nodes if n.bl_idname == "ShaderNodeTexImage")
    uv = np.array([d.uv[:] for d in mesh.uv_layers["UVMap"].data])
    # A roof corner's UV is its x, y over the photo plane (the photo seen from above).
    plane = objects["photo"]
    width, height = plane.dimensions.x, plane.dimensions.y
    expected = np.array([(mesh.vertices[loop.vertex_index].co.x / width, 1.0 + mesh.vertices[loop.vertex_index].co.y
                          / height) for loop in mesh.loops])
    report["solid"] = {
        "result": returned, "roles": sorted(objects), "materials": [m.name for m in mesh.materials],
        "kinds_used": kinds, "modifiers": [m.name for m in mesh_object.modifiers],
        "roof_texture": texture.image.name, "uv_range": [float(uv.min()), float(uv.max())],
        "roof_uv_error": float(np.abs(uv - expected).max()), "camera_untouched": camera_before == camera_after,
        "closed": closed, "normals_outward": volume > 0, "ground_z": ground_z, "walls_vertical": walls_vertical,
        "roof_planes": mesh_object.get("aim2pc_roof_planes", 0), "polygons": len(mesh.polygons),
    }

    undo = {}
    bpy.ops.ed.undo()
    undo["removed"] = "l_house" not in bpy.data.collections and "l_house mesh" not in bpy.data.objects
    undo["materials_removed"] = "l_house mesh wall" not in bpy.data.materials
    bpy.ops.ed.redo()
    undo["restored"] = "l_house" in bpy.data.collections
    undo["mesh_restored"] = "l_house mesh" in bpy.data.objects and len(bpy.data.objects["l_house mesh"].data.polygons) > 0
    report["solid"]["undo"] = undo

    # The solid carries the building's heights like its cloud; Set Building Heights on the solid moves both.
    mesh_object, cloud = bpy.data.objects["l_house mesh"], bpy.data.objects["l_house cloud"]
    keys = ("aim2pc_base_height", "aim2pc_eave_height", "aim2pc_top_height", "aim2pc_height_source")
    carried = {key: [mesh_object.get(key), cloud.get(key)] for key in keys}
    cloud_top = max(v.co.z for v in cloud.data.vertices)
    with bpy.context.temp_override(active_object=mesh_object, selected_objects=[mesh_object]):
        returned = sorted(bpy.ops.aim2pc.set_heights("EXEC_DEFAULT", eave_height=3.0, top_height=7.0))
    heights = cloud.data.attributes["height"]
    report["set_heights"] = {
        "carried": carried, "cloud_top_before": cloud_top, "returned": returned,
        "cloud_top": max(v.co.z for v in cloud.data.vertices), "cloud_height_attribute_top": max(
            d.value for d in heights.data), "mesh_top": max(v.co.z for v in mesh_object.data.vertices),
        "sources": [mesh_object["aim2pc_height_source"], cloud["aim2pc_height_source"]],
        "tops": [mesh_object["aim2pc_top_height"], cloud["aim2pc_top_height"]]}

    configure("VOLUME")
    returned = press()
    volume_object = bpy.data.objects["l_house.001 mesh"]
    evaluated = volume_object.evaluated_get(bpy.context.evaluated_depsgraph_get())
    report["volume"] = {"result": returned, "modifiers": [m.name for m in volume_object.modifiers],
                        "evaluated_polygons": len(evaluated.to_mesh().polygons)}
    evaluated.to_mesh_clear()
    Path(args.report).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(driver(sys.argv[1:]))
