"""The training-data generator through the real bpy module: procedural buildings, renders, masks, points.

Runs are tiny (3 buildings at 0.4 to 0.5 m per pixel, 2 Cycles samples, 1,500 points) and go through the
real entry point, ``python -m aim2pc_addon.datagen``, in subprocesses.
"""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SMALL = ["--gsd", "0.4", "0.5", "--points", "1500", "--samples", "2", "--seed", "5", "--threads", "1"]
PARTS = {"dt_roof_image": ".jpg", "masks": ".png", "points": ".npy", "meta": ".json", "res_obj": ".obj"}

pytestmark = pytest.mark.blender  # every test here drives bpy (the generator, or aim2pc_addon, which imports it)


def datagen(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "aim2pc_addon.datagen", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)


def building_files(folder: Path) -> dict:
    """Every file of the buildings (not the run's own records), by relative path, as bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.parent != folder}


@pytest.fixture(scope="session")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("datagen") / "three"
    result = datagen("--count", "3", "--out", str(out), "--workers", "2", *SMALL)
    assert result.returncode == 0, result.stderr[-3000:]
    return out


def test_three_buildings_write_the_layout_that_prepare_accepts(run, tmp_path):
    import cv2

    from engine.core.imaging import letterbox_mask
    from engine.core.masks import polygon_mask, read_mask
    from engine.data.prepare import prepare_dataset, read_label

    names = [f"syn5_{i:06d}" for i in range(3)]
    for part, suffix in PARTS.items():
        assert sorted(p.name for p in (run / part).iterdir()) == [n + suffix for n in names], part
    summary = json.loads((run / "summary.json").read_text())
    assert (summary["generated"], summary["failed"], summary["workers"]) == (3, 0, 2)
    assert json.loads((run / "failures.json").read_text()) == {}

    prepared = prepare_dataset(run, tmp_path / "prepared", points=1500, workers=1, progress=False)
    assert prepared["prepared"] == 3 and not prepared["skipped"]
    for name in names:
        meta = json.loads((run / "meta" / f"{name}.json").read_text())
        assert {"roof", "eave_m", "pitch_deg", "gsd_m", "sun_azimuth_deg", "sun_elevation_deg", "levels"} <= set(meta)
        assert 0.4 <= meta["gsd_m"] <= 0.5 and 3 <= meta["eave_m"] <= 20
        with np.load(tmp_path / "prepared" / "buildings" / f"{name}.npz") as arrays:
            # prepare used the Blender-sampled points and the rendered mask, not its own
            points = np.load(run / "points" / f"{name}.npy")
            restored = arrays["points"] * arrays["radius"] + arrays["centroid"]
            np.testing.assert_allclose(restored, points, atol=1e-3)
            rendered = read_mask(run / "masks" / f"{name}.png")
            np.testing.assert_array_equal(arrays["mask"], letterbox_mask(rendered, arrays["mask"].shape[0]))
        # the points stand on the ground and reach the roof's top, in source pixels
        assert points[:, 2].min() == pytest.approx(0.0, abs=0.05)
        assert points[:, 2].max() * meta["gsd_m"] <= meta["levels"]["top_m"] + 1e-3
        assert points[:, 2].max() * meta["gsd_m"] > meta["levels"]["top_m"] - 0.5
        # the rendered mask covers the points above the eaves (pixel rows are -y; walls on the outline may
        # fall a pixel outside)
        mask = cv2.dilate(read_mask(run / "masks" / f"{name}.png").astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        rows = np.clip((-points[:, 1]).astype(int), 0, mask.shape[0] - 1)
        cols = np.clip(points[:, 0].astype(int), 0, mask.shape[1] - 1)
        roof = points[:, 2] > meta["levels"]["eave_m"] / meta["gsd_m"] + 0.5
        assert mask[rows[roof], cols[roof]].mean() > 0.99
        # and the label prepare would draw without it agrees with it
        label = polygon_mask(*read_label(run / "dt_roof_label" / f"{name}.verts",
                                         run / "dt_roof_label" / f"{name}.faces"), rendered.shape)
        assert (label & rendered).sum() / (label | rendered).sum() > 0.85


def test_the_same_seed_gives_identical_files_whatever_the_workers(run, tmp_path):
    again = tmp_path / "again"
    result = datagen("--count", "3", "--out", str(again), "--workers", "1", *SMALL)
    assert result.returncode == 0, result.stderr[-3000:]
    first, second = building_files(run), building_files(again)
    assert sorted(first) == sorted(second)
    different = [name for name in first if first[name] != second[name]]
    assert different == []


def test_a_rerun_resumes_and_other_settings_are_refused(run):
    before = {p: p.stat().st_mtime_ns for p in run.rglob("syn5_00000[0-2].*")}
    result = datagen("--count", "4", "--out", str(run), "--workers", "1", *SMALL)
    assert result.returncode == 0, result.stderr[-3000:]
    summary = json.loads((run / "summary.json").read_text())
    assert (summary["resumed"], summary["generated"]) == (3, 1)
    assert {p: p.stat().st_mtime_ns for p in before} == before
    assert (run / "meta" / "syn5_000003.json").is_file()

    refused = datagen("--count", "4", "--out", str(run), *SMALL[:-4], "--seed", "6")
    assert refused.returncode == 2 and refused.stderr.startswith("error: ") and "other settings" in refused.stderr
    assert {p: p.stat().st_mtime_ns for p in before} == before

    # A nadir run of version 3 makes the same files as this version's, so it resumes; an off-nadir one does not.
    record = json.loads((run / "run.json").read_text())
    (run / "run.json").write_text(json.dumps({**record, "version": 3}))
    assert datagen("--count", "4", "--out", str(run), "--workers", "1", *SMALL).returncode == 0
    tilted = run.parent / "tilted_v3"
    tilted.mkdir()
    (tilted / "run.json").write_text(json.dumps({**record, "version": 3,
                                                 "options": {**record["options"], "off_nadir_deg": 10.0}}))
    refused = datagen("--count", "1", "--out", str(tilted), *SMALL, "--off-nadir", "10")
    assert refused.returncode == 2 and "other settings" in refused.stderr
    assert sorted(p.name for p in tilted.iterdir()) == ["run.json"]
    (run / "run.json").write_text(json.dumps(record))


def test_an_off_nadir_view_labels_the_building_where_the_view_shows_it(tmp_path):
    """A tilted view shows the roof displaced by its height: its label, mesh and points must follow the view
    (a nadir label sits metres off a tilted mask), with true heights."""
    import cv2

    from engine.core.imaging import letterbox_mask
    from engine.core.masks import polygon_mask, read_mask
    from engine.data.prepare import prepare_dataset, read_label

    out = tmp_path / "tilted"
    result = datagen("--count", "2", "--out", str(out), "--workers", "1", *SMALL, "--seed", "10", "--off-nadir", "25")
    assert result.returncode == 0, result.stderr[-3000:]
    prepare_dataset(out, tmp_path / "prepared", points=1500, workers=1, progress=False)
    for name in ("syn10_000000", "syn10_000001"):
        meta = json.loads((out / "meta" / f"{name}.json").read_text())
        assert meta["off_nadir_deg"] > 10  # the eaves (6 m and more here) seen over a metre off the footprint
        rendered = read_mask(out / "masks" / f"{name}.png")
        grown = cv2.dilate(rendered.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        # every sampled point, walls too, is in the crop (grown for the tilt) where the view shows the building
        points = np.load(out / "points" / f"{name}.npy")
        cols, rows = points[:, 0], -points[:, 1]
        assert cols.min() >= 0 and rows.min() >= 0 and cols.max() < meta["width"] and rows.max() < meta["height"]
        assert grown[rows.astype(int), cols.astype(int)].mean() > 0.99
        # ... at its true height
        assert points[:, 2].min() == pytest.approx(0.0, abs=0.05)
        assert points[:, 2].max() * meta["gsd_m"] == pytest.approx(meta["levels"]["top_m"], abs=0.5)
        # the roof label lies on the rendered mask, which adds only the walls the view sees
        vertices, faces = read_label(out / "dt_roof_label" / f"{name}.verts", out / "dt_roof_label" / f"{name}.faces")
        assert vertices.min() >= 0 and vertices[:, 0].max() <= meta["width"] and vertices[:, 1].max() <= meta["height"]
        label = polygon_mask(vertices, faces, rendered.shape)
        assert (label & grown).sum() / label.sum() > 0.99
        # and prepare's height target (a top-down z-buffer of the mesh) covers what the mask covers
        with np.load(tmp_path / "prepared" / "buildings" / f"{name}.npz") as arrays:
            covered, mask = arrays["roof_height"] > 0, arrays["mask"]
            np.testing.assert_array_equal(mask, letterbox_mask(rendered, mask.shape[0]))
            assert (covered & mask).sum() / (covered | mask).sum() > 0.9


def test_an_orthorectified_view_keeps_the_ground_in_place_and_leans_the_roof_by_its_height(tmp_path):
    """--orthorectify: the tilted view resampled onto the ground, as an orthophoto is. The walls' feet stay on
    the footprint seen straight down (footprints/), the eaves sit eave x lean_per_m off it, away from the
    camera, and lean_per_m is tan(tilt)."""
    import math

    import cv2

    from engine.core.masks import read_mask

    out = tmp_path / "rectified"
    result = datagen("--count", "1", "--out", str(out), "--workers", "1", *SMALL, "--seed", "11", "--off-nadir", "20",
                     "20", "--off-nadir-azimuth", "200", "--orthorectify", "--roofs", "flat")
    assert result.returncode == 0, result.stderr[-3000:]
    meta = json.loads((out / "meta" / "syn11_000000.json").read_text())
    lean = np.array(meta["lean_per_m"])
    assert meta["orthorectified"] and meta["off_nadir_deg"] == pytest.approx(20.0)
    assert np.linalg.norm(lean) == pytest.approx(math.tan(math.radians(20.0)), rel=1e-6)
    assert math.degrees(math.atan2(lean[0], lean[1])) % 360 == pytest.approx(20.0, abs=1e-6)  # away from 200
    footprint = read_mask(out / "footprints" / "syn11_000000.png")
    seen = read_mask(out / "masks" / "syn11_000000.png")
    shift = lean * meta["levels"]["eave_m"] / meta["gsd_m"]
    moved = cv2.warpAffine(footprint.astype(np.uint8), np.float32([[1, 0, shift[0]], [0, 1, -shift[1]]]),
                           footprint.shape[::-1], flags=cv2.INTER_NEAREST) > 0
    assert (moved & seen).sum() / moved.sum() > 0.98 and shift[1] > 5  # the roof, pixels north of the footprint
    points = np.load(out / "points" / "syn11_000000.npy")
    feet = points[points[:, 2] < 0.05 * points[:, 2].max()]
    grown = cv2.dilate(footprint.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert grown[(-feet[:, 1]).astype(int), feet[:, 0].astype(int)].mean() > 0.98
    refused = datagen("--count", "1", "--out", str(tmp_path / "flat"), *SMALL, "--orthorectify")
    assert refused.returncode == 2 and "--off-nadir" in refused.stderr


def test_a_tilted_view_labels_only_the_roof_faces_it_sees_from_above():
    """A slope steeper than 90 degrees less the tilt, facing away from the camera (a mansard's lower slope),
    is hidden from the view; the same slope facing the camera, and every slope seen straight down, are not."""
    from aim2pc_addon.datagen.dataset import Frame
    from aim2pc_addon.datagen.render import as_seen, facing_camera

    rise = np.tan(np.radians(70))
    world = np.array([[0, 0, 0], [1, 0, 0], [1, 1, rise], [0, 1, rise],  # rises to the north: faces south
                      [0, 0, rise], [1, 0, rise], [1, 1, 0], [0, 1, 0]], float)  # falls to the north
    slopes = [[0, 1, 2, 3], [4, 5, 6, 7]]
    frame = Frame.from_crop(left=-10.0, top=10.0, width=40, height=40, gsd=0.5)
    assert facing_camera(world, as_seen(world, frame, 25.0, 0.0), slopes) == [[4, 5, 6, 7]]  # camera to the north
    assert facing_camera(world, as_seen(world, frame, 25.0, 180.0), slopes) == [[0, 1, 2, 3]]
    assert facing_camera(world, as_seen(world, frame, 15.0, 0.0), slopes) == slopes  # 70 < 90 - 15: both seen
    assert facing_camera(world, as_seen(world, frame), slopes) == slopes


def test_a_tilted_view_keeps_the_whole_building_in_its_crop():
    """The crop grows by the top's height times sin(tilt): every corner of 400 buildings drawn at up to 25
    degrees off nadir is seen inside it (version 3's crops let 22 of these reach up to 3.9 m past the edge)."""
    from aim2pc_addon.datagen.dataset import Frame
    from aim2pc_addon.datagen.render import as_seen
    from engine.data import synthetic

    options = synthetic.Options(off_nadir_deg=25.0)
    for index in range(400):
        spec = synthetic.sample_spec(synthetic.building_seed(7, index), options)
        corners = np.vstack([vertices for vertices, _ in synthetic.building_solids(spec)[0]])
        angle = np.radians(spec.yaw_deg)  # the building's own frame turned by its yaw, as the scene places it
        turn = np.array([[np.cos(angle), np.sin(angle)], [-np.sin(angle), np.cos(angle)]])
        world = np.column_stack([corners[:, :2] @ turn, corners[:, 2]])
        frame = Frame.from_crop(gsd=spec.gsd_m, **spec.crop)
        seen = frame.pixels(as_seen(world, frame, spec.off_nadir_deg, spec.off_nadir_azimuth_deg))
        assert seen[:, :2].min() >= 0 and seen[:, 0].max() <= frame.width and seen[:, 1].max() <= frame.height


def test_a_failed_building_is_recorded_and_the_others_finish(tmp_path):
    out = tmp_path / "failing"
    (out / "dt_roof_image" / "syn5_000001.jpg").mkdir(parents=True)  # its view cannot be written there
    result = datagen("--count", "3", "--out", str(out), "--workers", "1", *SMALL)
    assert result.returncode == 1
    failures = json.loads((out / "failures.json").read_text())
    assert list(failures) == ["syn5_000001"] and "syn5_000001.jpg" in failures["syn5_000001"]
    assert (out / "meta" / "syn5_000000.json").is_file() and (out / "meta" / "syn5_000002.json").is_file()
    # nothing of the failed building is left for prepare to half-read
    assert [p.name for p in out.rglob("syn5_000001.*") if p.is_file()] == []
    assert "failed syn5_000001" in result.stderr


def test_bad_arguments_are_one_line_and_write_nothing(tmp_path):
    result = datagen("--count", "2", "--out", str(tmp_path / "x"), "--roofs", "gable,dome")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "error: unknown roof type(s) dome: choose from gable, hip, flat, shed, pyramid, mansard"]
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("footprint", ["rectangle", "L"])
def test_each_roof_type_has_the_heights_of_its_parameters(footprint):
    import bpy

    from aim2pc_addon.datagen import scene
    from engine.data import synthetic

    options = synthetic.Options(footprints=(footprint,))
    for roof in synthetic.ROOFS:
        spec = synthetic.sample_spec(11, dataclasses.replace(options, roofs=(roof,)), name=roof)
        assert spec.roof == roof
        if roof in ("gable", "hip", "shed", "pyramid"):  # the draw gives half of them an overhang: give it here
            spec = dataclasses.replace(spec, overhang_m=0.5)
        bpy.ops.wm.read_factory_settings(use_empty=True)
        building = scene.build_building(spec, bpy.context.scene.collection)
        heights = np.array([v.co.z for v in building.data.vertices])
        levels = synthetic.roof_levels(spec)
        slope = np.tan(np.radians(spec.pitch_deg))
        assert heights.min() == pytest.approx(0.0, abs=1e-4)
        assert heights.max() == pytest.approx(levels["top_m"], abs=1e-3), roof
        if not spec.overhang_m:  # the roof meets the walls at the eaves: a ring of vertices at the eave height
            assert np.sum(np.abs(heights - spec.eave_m) < 1e-3) >= 4, roof
        width = min(x1 - x0 if axis == "y" else y1 - y0 for x0, y0, x1, y1, axis in spec.wings)
        expected_top = {"gable": spec.eave_m + width / 2 * slope, "hip": spec.eave_m + width / 2 * slope,
                        "pyramid": spec.eave_m + width / 2 * slope, "shed": spec.eave_m + width * slope,
                        "flat": spec.eave_m + spec.parapet_m}
        if footprint == "rectangle" and roof in expected_top:
            assert heights.max() == pytest.approx(expected_top[roof], abs=1e-3), roof
        if roof == "mansard":
            assert any(np.sum(np.abs(heights - b) < 1e-3) >= 4 for b in levels["break_m"])
        if roof == "flat":  # a parapet stands on the roof, whose own surface is at the eaves
            assert 0.3 <= spec.parapet_m <= 1.2 and spec.overhang_m == 0.0
        if footprint == "rectangle" and roof in ("gable", "hip", "shed", "pyramid"):
            # the roof planes run on past the walls and down; the walls end under the fascia (the soffit)
            assert heights[heights > 0.01].min() == pytest.approx(spec.eave_m - spec.overhang_m * slope
                                                                  - synthetic.FASCIA_M, abs=1e-3), roof
        bad_up = [p for p in building.data.polygons if p.normal.z > 0.2 and p.center.z < 1e-3]
        assert not bad_up  # the only face at ground level is the floor, facing down


def test_sloped_roofs_show_tile_courses_along_their_slope_and_flat_roofs_none(tmp_path):
    """Seen from above, a shed with courses is striped across its slope (the cue that tells it from a flat
    roof); without courses, or on a flat roof, the roof's texture has no direction."""
    import bpy
    import cv2

    from aim2pc_addon.datagen import dataset
    from aim2pc_addon.datagen import render, scene
    from engine.data import synthetic

    def striping(spec) -> float:
        """Variance of the roof's mean brightness across the lines of constant height over that along them."""
        x0, y0, x1, y1, _ = spec.wings[0]
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        frame = dataset.Frame.from_crop(gsd=0.05, left=cx - 1.5, top=cy + 1.5, width=60, height=60)
        scene.build_scene(spec)
        path = str(tmp_path / f"{spec.name}.jpg")
        render.render_view(bpy.context.scene, frame, path, samples=4, threads=1)
        grey = cv2.imread(path, cv2.IMREAD_GRAYSCALE).astype(float)
        rows, columns = grey.mean(axis=1).var(), grey.mean(axis=0).var()
        return max(rows, columns) / min(rows, columns)

    plain = dict(yaw_deg=0.0, trees=[], cars=[], neighbours=[], overhang_m=0.0, sun_elevation_deg=70.0)
    shed = synthetic.sample_spec(3, synthetic.Options(roofs=("shed",), footprints=("rectangle",)), name="shed")
    flat = synthetic.sample_spec(3, synthetic.Options(roofs=("flat",), footprints=("rectangle",)), name="flat")
    assert 0.25 <= shed.course_m <= 0.5 and flat.course_m == 0.0
    shed = dataclasses.replace(shed, pitch_deg=30.0, course_m=0.4, **plain)
    assert striping(shed) > 10 * striping(dataclasses.replace(shed, course_m=0.0, name="bare"))
    assert striping(dataclasses.replace(flat, plant=[], **plain)) < 5


def test_flat_roofs_carry_plant_that_the_mask_and_the_building_leave_out(tmp_path):
    """Rooftop units stand inside the parapet of flat roofs only; they show in the view (a cue at the
    building's scale) but not in the mask, as LoD2 leaves them out of the building."""
    import bpy
    import cv2

    from aim2pc_addon.datagen import dataset
    from aim2pc_addon.datagen import render, scene
    from engine.data import synthetic

    flats = [synthetic.sample_spec(seed, synthetic.Options(roofs=("flat",)), name=f"flat{seed}") for seed in range(40)]
    assert {len(spec.plant) for spec in flats} == set(range(7))
    clear = synthetic.PARAPET_THICKNESS_M + synthetic.PLANT_CLEARANCE_M
    for spec in flats:
        for x, y, width, depth, tall, _grey in spec.plant:
            assert 0.4 <= tall <= 1.5 and 0.8 <= min(width, depth) and max(width, depth) <= 3.0
            assert any(x0 + clear <= x - width / 2 and x + width / 2 <= x1 - clear and
                       y0 + clear <= y - depth / 2 and y + depth / 2 <= y1 - clear for x0, y0, x1, y1, _ in spec.wings)
    assert all(synthetic.sample_spec(seed, synthetic.Options(roofs=(roof,))).plant == []
               for seed in range(5) for roof in synthetic.ROOFS if roof != "flat")

    spec = dataclasses.replace(next(s for s in flats if len(s.plant) >= 2), trees=[], cars=[], neighbours=[],
                               sun_elevation_deg=70.0)
    gsd = 0.25
    crop = spec.crop
    frame = dataset.Frame.from_crop(gsd=gsd, left=crop["left"], top=crop["top"],
                                    width=int(crop["width"] * spec.gsd_m / gsd), height=int(crop["height"] * spec.gsd_m / gsd))

    def renders(spec):
        building = scene.build_scene(spec)
        view, mask = str(tmp_path / f"{spec.name}.jpg"), str(tmp_path / f"{spec.name}_mask.png")
        render.render_view(bpy.context.scene, frame, view, samples=4, threads=1)
        render.render_mask(bpy.context.scene, building, frame, mask, threads=1)
        return cv2.imread(view, cv2.IMREAD_GRAYSCALE).astype(int), cv2.imread(mask, cv2.IMREAD_GRAYSCALE)

    view, mask = renders(spec)
    bare_view, bare_mask = renders(dataclasses.replace(spec, plant=[], name="bare"))
    assert np.array_equal(mask, bare_mask)
    yaw = np.radians(spec.yaw_deg)
    for x, y, *_ in spec.plant:  # the unit's centre, turned with the building, in the view's pixels
        column = (x * np.cos(yaw) - y * np.sin(yaw) - crop["left"]) / gsd
        row = (crop["top"] - (x * np.sin(yaw) + y * np.cos(yaw))) / gsd
        assert mask[int(row), int(column)] == 255  # on the roof, in the mask
        assert abs(view[int(row), int(column)] - bare_view[int(row), int(column)]) > 20


def test_neighbours_fit_a_crop_smaller_than_themselves():
    """Buildings 222 and 270 of seed 2 drew a neighbour longer than their crop's edge (it failed before)."""
    from engine.data import synthetic

    for index in (222, 270):
        spec = synthetic.sample_spec(synthetic.building_seed(2, index), name=synthetic.building_name(2, index))
        left, top = spec.crop["left"], spec.crop["top"]
        right, bottom = left + spec.crop["width"] * spec.gsd_m, top - spec.crop["height"] * spec.gsd_m
        for x0, y0, x1, y1, _, _ in spec.neighbours:
            assert x0 < x1 and y0 < y1
            assert x1 > left and x0 < right and y1 > bottom and y0 < top  # it reaches into the crop


def test_the_panel_lists_the_engines_roof_types():
    from aim2pc_addon.reconstruct.properties import ROOF_ITEMS
    from engine.data.synthetic import ROOFS

    assert tuple(item[0] for item in ROOF_ITEMS) == ROOFS


def test_the_panel_gives_the_generator_the_settings_the_command_line_gives(tmp_path):
    """Generate Dataset's arguments from the panel's float32 properties parse to the same run settings (so
    the same files) as the command line typed with the same values."""
    import argparse

    import bpy
    from bpy.props import PointerProperty

    from aim2pc_addon.datagen import cli
    from aim2pc_addon.datagen.operators import generate_arguments
    from aim2pc_addon.reconstruct.properties import AIM2PCSettings

    bpy.utils.register_class(AIM2PCSettings)
    bpy.types.Scene.aim2pc_generator_test = PointerProperty(type=AIM2PCSettings)
    scene = bpy.data.scenes.new("generator arguments")
    try:
        settings = scene.aim2pc_generator_test
        settings.generate_seed, settings.generate_gsd_min, settings.generate_gsd_max = 7, 0.05, 0.3
        assert settings.generate_gsd_min != 0.05  # Blender keeps it as a float32
        panel = generate_arguments(settings, str(tmp_path), ["gable", "hip"])
    finally:
        bpy.data.scenes.remove(scene)
        del bpy.types.Scene.aim2pc_generator_test
        bpy.utils.unregister_class(AIM2PCSettings)
    typed = ["--out", str(tmp_path), "--count", "100", "--seed", "7", "--workers", "1", "--roofs", "gable,hip",
             "--gsd", "0.05", "0.3", "--points", "10000", "--samples", "16"]
    parser = cli.add_arguments(argparse.ArgumentParser())
    assert panel == typed
    assert cli.settings_of(parser.parse_args(panel)) == cli.settings_of(parser.parse_args(typed))


@pytest.mark.slow
def test_the_panels_job_shows_progress_and_cancel_stops_the_generator(tmp_path):
    """What Generate Dataset runs: the generator as a subprocess, its progress on the job, Cancel ending it."""
    import time

    from aim2pc_addon.common import jobs
    from aim2pc_addon.datagen.operators import run_datagen

    out = tmp_path / "panel"
    COUNT = 6  # enough that a Cancel right after the start lands before the last, even on a busy machine
    steps, outcome = [], {}
    jobs.listeners.append(lambda job: steps.append((job.step, job.total)))
    try:
        jobs.start("Generating dataset", lambda job: run_datagen(["--out", str(out), "--count", str(COUNT), *SMALL], job),
                   lambda job, kind, payload: outcome.update(kind=kind, payload=payload), sync=False)
        deadline = time.monotonic() + 600
        while jobs.busy() and time.monotonic() < deadline:
            jobs.poll()
            job = jobs.current()
            if job is not None and job.total and not job.cancelling:  # cancel once the generator has started
                jobs.cancel()
            time.sleep(0.05)
    finally:
        jobs.listeners.clear()
    assert outcome["kind"] == "cancelled"
    assert steps[0] == (0, COUNT) and steps[-1][0] < COUNT
    finished = sorted(p.name for p in (out / "meta").glob("*.json")) if (out / "meta").is_dir() else []
    assert len(finished) < COUNT
    # the resumed run finishes what the cancelled one left, on the synchronous path of background mode
    jobs.start("Generating dataset", lambda job: run_datagen(["--out", str(out), "--count", str(COUNT), *SMALL], job),
               lambda job, kind, payload: outcome.update(kind=kind, payload=payload), sync=True)
    assert outcome["kind"] == "done"
    assert outcome["payload"]["resumed"] == len(finished) and outcome["payload"]["done"] == COUNT - len(finished)


@pytest.mark.slow
@pytest.mark.bench
def test_the_height_reader_learns_metres_from_generated_buildings(run, tmp_path):
    """bench/experiments/height_from_shadows.py, a smoke test of the experiment (docs/experiments/): its
    targets and scales are the generated meta's; 20 training steps bring a reader's heights nearer the truth
    than the untrained reader's (whether it beats a constant takes the experiment's thousands of buildings and
    steps, not a test's three); its report pairs the buildings with their truth, and a re-run reuses a reader
    only where it was trained on the same buildings with the same settings."""
    from bench.experiments import height_from_shadows as bench
    from engine.core.camera import Letterbox
    from engine.data.prepare import prepare_dataset

    prepared = tmp_path / "prepared"
    prepare_dataset(run, prepared, points=1500, workers=1, progress=False)
    heights = bench.load_heights(prepared, run)
    for i, name in enumerate(heights["names"]):
        meta = json.loads((run / "meta" / f"{name}.json").read_text())
        assert heights["rows"]["target"][i].tolist() == pytest.approx([meta["levels"]["eave_m"],
                                                                      meta["levels"]["top_m"]])
        with np.load(prepared / "buildings" / f"{name}.npz") as arrays:
            letterbox = Letterbox(*arrays["letterbox"].tolist(), size=arrays["image"].shape[0])
            input_pixels_per_letterbox_pixel = arrays["image"].shape[0] / bench.RESOLUTION
        metres_per_pixel = meta["gsd_m"] / letterbox.scale * input_pixels_per_letterbox_pixel
        assert heights["rows"]["log_scale"][i].exp().item() == pytest.approx(metres_per_pixel, rel=1e-5)

    truth = heights["rows"]["target"].numpy()
    untrained, trained = (bench.train_reader(heights["rows"], "view", steps=steps, batch_size=8, lr=3e-3,
                                             progress=False) for steps in (0, 20))
    error = {name: float(np.abs(bench.read_heights(model, heights["rows"], "view") - truth).mean())
             for name, model in (("untrained", untrained), ("trained", trained))}
    assert error["trained"] < error["untrained"], error

    out = tmp_path / "out"
    args = ["--train", str(prepared), "--train-source", str(run), "--test", str(prepared), "--test-source", str(run),
            "--steps", "2", "--out", str(out), "--quiet"]
    assert bench.main(args) == 0
    first = {p.name: p.stat().st_mtime_ns for p in out.glob("*.pt")}
    assert sorted(first) == ["footprint.pt", "view.pt"]
    report = json.loads((out / "report.json").read_text())
    assert report["reused"] == {"view": False, "footprint": False}
    assert [row["truth_m"] for row in report["per_building"]] == truth.tolist()
    assert bench.main(args) == 0
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("*.pt")} == first
    again = json.loads((out / "report.json").read_text())
    assert again.pop("reused") == {"view": True, "footprint": True}
    assert again == {key: value for key, value in report.items() if key != "reused"}
    _, reused = bench.trained_reader(out, heights["names"][:2], heights["rows"], "view", 2, progress=False)
    assert not reused  # other buildings: trained again
    with pytest.raises(SystemExit, match="meta/syn5_000000.json is missing"):
        bench.load_heights(prepared, tmp_path)
