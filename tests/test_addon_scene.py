"""The scene the add-on lights, through the real bpy module: one sun (the photo's, or straight down where it is
not known), a sky without a sun disc, the photo's own colours; and docs/addon.md's "From a script" run as
written."""
from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from test_addon_extension import build_extension

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.blender


@pytest.fixture
def fresh():
    """An empty scene (no world, no objects) and a collection in it, removed afterwards with what was made."""
    import bpy

    from aim2pc_addon.common.scene import Builder

    scene = bpy.data.scenes.new("AIM2PC light test")
    collection = bpy.data.collections.new("AIM2PC light test")
    scene.collection.children.link(collection)
    builder = Builder()
    yield scene, collection, builder
    builder.discard()
    bpy.data.collections.remove(collection)
    bpy.data.scenes.remove(scene)


def suns(scene) -> list:
    return [obj for obj in scene.objects if obj.type == "LIGHT" and obj.data.type == "SUN"]


def shining(obj) -> np.ndarray:
    """Where a lamp's light goes: its local -Z in the world (the lamp has no parent)."""
    from mathutils import Vector

    return np.array(obj.rotation_euler.to_matrix() @ Vector((0.0, 0.0, -1.0)))


def sky_nodes(world) -> list:
    return [node for node in world.node_tree.nodes if node.bl_idname == "ShaderNodeTexSky"]


@pytest.mark.parametrize("azimuth, elevation", [(124.0, 48.0), (30.0, 30.0), (270.0, 65.0)])
def test_a_known_sun_is_the_one_lamp_shining_from_the_photos_sun(fresh, azimuth, elevation):
    from aim2pc_addon.common.scene import light_the_scene, show_photo_colours

    scene, collection, builder = fresh
    added = light_the_scene(builder, scene, collection, (azimuth, elevation))
    show_photo_colours(scene, added)
    (sun,) = suns(scene)
    a, e = math.radians(azimuth), math.radians(elevation)
    towards_sun = np.array([math.sin(a) * math.cos(e), math.cos(a) * math.cos(e), math.sin(e)])  # x east, y north
    assert shining(sun) == pytest.approx(-towards_sun, abs=1e-6)
    assert (sun["aim2pc_sun"], sun["aim2pc_sun_azimuth"], sun["aim2pc_sun_elevation"]) == ("photo", azimuth, elevation)
    # A level surface gets the same share of sunlight whatever the elevation.
    assert sun.data.energy * math.sin(e) == pytest.approx(0.45 * math.pi)
    (sky,) = sky_nodes(scene.world)
    assert not sky.sun_disc and sky.sun_elevation == pytest.approx(e)
    assert scene.view_settings.view_transform == "Standard" and scene.view_settings.look == "None"
    # A second result in the same scene adds no second sun (nor a sky).
    assert light_the_scene(builder, scene, collection, (10.0, 20.0)) == [] and len(suns(scene)) == 1


def test_an_unknown_sun_is_a_soft_light_straight_down(fresh):
    from aim2pc_addon.common.scene import light_the_scene

    scene, collection, builder = fresh
    light_the_scene(builder, scene, collection, None)
    (sun,) = suns(scene)
    assert shining(sun) == pytest.approx([0.0, 0.0, -1.0], abs=1e-9)
    assert sun["aim2pc_sun"] == "overhead" and "aim2pc_sun_azimuth" not in sun
    assert math.degrees(sun.data.angle) == pytest.approx(20.0)  # wide: soft shadows under the buildings
    assert not sky_nodes(scene.world)[0].sun_disc


def test_a_scenes_own_lights_world_and_colour_management_are_left_alone(fresh):
    import bpy

    from aim2pc_addon.common.scene import light_the_scene, show_photo_colours

    scene, collection, builder = fresh
    lamp = builder.keep(bpy.data.objects.new("user lamp", builder.keep(bpy.data.lights.new("user lamp", "POINT"))))
    scene.collection.objects.link(lamp)
    world = builder.keep(bpy.data.worlds.new("user world"))
    scene.world = world
    scene.view_settings.view_transform = "AgX"
    added = light_the_scene(builder, scene, collection, (124.0, 48.0))
    show_photo_colours(scene, added)
    assert added == [] and not suns(scene) and scene.world == world
    assert [obj.name for obj in scene.objects] == ["user lamp"] and scene.view_settings.view_transform == "AgX"


def test_images_the_add_on_loads_are_srgb_and_a_users_own_keep_theirs(tmp_path):
    import bpy
    import cv2

    from aim2pc_addon.common.scene import Builder, load_image

    grey16 = tmp_path / "grey16.png"
    cv2.imwrite(str(grey16), np.full((8, 8), 30000, np.uint16))
    builder = Builder()
    try:
        image = load_image(builder, str(grey16))
        assert image.colorspace_settings.name == "sRGB"
        pixels = np.array(image.pixels[:]).reshape(-1, 4)
        assert np.ptp(pixels[:, :3], axis=1).max() < 1e-6  # grey stays grey
        image.colorspace_settings.name = "Non-Color"  # the user's choice for an image already in the file
        assert load_image(builder, str(grey16)) == image and image.colorspace_settings.name == "Non-Color"
    finally:
        builder.discard()
    assert not any(i.filepath == str(grey16) for i in bpy.data.images)


@pytest.mark.slow
@pytest.mark.parametrize("azimuth, elevation", [(124.0, 48.0), (30.0, 30.0), (None, None)])
def test_a_rendered_box_casts_its_shadow_away_from_the_photos_sun_on_grey_ground_that_stays_grey(
        fresh, tmp_path, azimuth, elevation):
    """Cycles from straight above (80 x 80 px over 40 m, 8 samples): a 4 x 4 x 6 m box on a grey (128) photo
    plane; the shadow's centre lies towards azimuth + 180°, the sunlit ground renders the photo's grey."""
    import bpy
    import cv2

    from aim2pc_addon.common.scene import ground_plane, light_the_scene, load_image, photo_material, \
        show_photo_colours

    scene, collection, builder = fresh
    cv2.imwrite(str(tmp_path / "grey.png"), np.full((64, 64), 128, np.uint8))
    image = load_image(builder, str(tmp_path / "grey.png"))
    plane = builder.keep(bpy.data.objects.new("ground", ground_plane(
        builder, "ground", 40.0, 40.0, photo_material(builder, "ground", image))))
    plane.location = (-20.0, 20.0, 0.0)
    box_mesh = builder.keep(bpy.data.meshes.new("box"))
    box_mesh.from_pydata([(x, y, z) for x in (-2, 2) for y in (-2, 2) for z in (0, 6)], [],
                         [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)])
    box_mesh.update()
    box = builder.keep(bpy.data.objects.new("box", box_mesh))
    camera = builder.keep(bpy.data.objects.new("camera", builder.keep(bpy.data.cameras.new("camera"))))
    camera.data.type, camera.data.ortho_scale, camera.location = "ORTHO", 40.0, (0.0, 0.0, 50.0)
    for obj in (plane, box, camera):
        collection.objects.link(obj)
    sun = (azimuth, elevation) if azimuth is not None else None
    show_photo_colours(scene, light_the_scene(builder, scene, collection, sun))
    scene.camera = camera
    scene.render.engine = "CYCLES"
    scene.cycles.samples, scene.cycles.device = 8, "CPU"
    scene.render.resolution_x = scene.render.resolution_y = 80
    scene.render.resolution_percentage = 100
    scene.render.filepath = str(tmp_path / "box.png")
    bpy.ops.render.render(write_still=True, scene=scene.name)
    rendered = cv2.imread(scene.render.filepath)[:, :, ::-1].astype(float)
    brightness = rendered.mean(axis=2)
    ground = np.ones(brightness.shape, bool)
    ground[35:45, 35:45] = False  # the box's top: 4 m at 2 px per metre around the centre
    lit = np.median(brightness[ground])
    shadow = ground & (brightness < 0.85 * lit)
    assert lit == pytest.approx(128, abs=8)
    assert np.ptp(rendered[ground], axis=1).mean() < 2.0  # grey stays grey
    rows, cols = np.nonzero(shadow)
    if sun is None:  # straight down: the shadow is under the box, none shows around it
        assert len(rows) == 0
        return
    assert len(rows) > 15
    towards = math.degrees(math.atan2(cols.mean() - 39.5, 39.5 - rows.mean())) % 360.0
    assert abs((towards - (azimuth + 180.0) + 180.0) % 360.0 - 180.0) < 10.0, towards


def from_a_script() -> str:
    """docs/addon.md's "From a script" code block, as written."""
    text = (REPO / "docs" / "addon.md").read_text()
    section = text[text.index("## From a script"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


@pytest.mark.slow
def test_the_docs_script_installs_imports_edits_and_undoes_in_a_bpy_only_python(tmp_path):
    """The section's code, run twice with the same user folder: installed and enabled in the first session,
    enabled from the saved preferences in the second; one sun; the heights set, then one undo takes them
    back and the block stays. This Python has the engine's packages, so the script skips their install."""
    sys.path.insert(0, str(REPO / "examples"))
    from make_block import make_block

    extension = build_extension(tmp_path / "aim2pc-0.1.0.zip")
    block = make_block(tmp_path / "block", count=3)
    script = tmp_path / "aim2pc_script.py"
    script.write_text(from_a_script())
    (tmp_path / "user").mkdir()
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(tmp_path / "user"), PYTHONPATH="")
    printed = []
    for _session in range(2):
        done = subprocess.run([sys.executable, str(script), extension.name, block["tif"], block["geojson"], "out"],
                              cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900)
        assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
        printed.append(done.stdout)
    assert "AIM2PC installed and enabled" in printed[0]
    assert "AIM2PC enabled from the saved preferences" in printed[1]
    for output in printed:
        assert "imported ['H0000', 'H0001'] suns ['AIM2PC sun']" in output
        old, new = (float(v) for v in re.search(r"H0000: top ([\d.]+) m -> ([\d.]+) m", output).groups())
        assert new == 9.0 and old != new
        assert f"undone: H0000 top {old:.2f} m, 2 buildings" in output


def test_the_generator_in_a_python_with_bpy_alone_says_in_one_line_what_to_install(tmp_path):
    """plyfile hidden from the import system (None in sys.modules: import and find_spec both fail), then the
    generator's own entry point, as ``python -m aim2pc_addon.datagen`` runs it."""
    hide = ("import runpy, sys; sys.modules['plyfile'] = None; "
            f"sys.argv = ['datagen', '--count', '1', '--out', {str(tmp_path / 'out')!r}]; "
            "runpy.run_module('aim2pc_addon.datagen', run_name='__main__', alter_sys=True)")
    done = subprocess.run([sys.executable, "-c", hide], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert lines == ["error: python -m aim2pc_addon.datagen needs plyfile beside bpy: pip install 'plyfile==1.1' "
                     "(or pip install -r requirements.txt, everything the engine uses)"], done.stderr
    assert not (tmp_path / "out").exists()
