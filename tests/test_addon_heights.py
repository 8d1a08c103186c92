"""The heights in Blender, through the installed extension and the real bpy module (no mocks): Import City Block
with a surface model (an nDSM, a DSM with its Terrain, a part-covering nDSM) on the real Bresse block, its
buildings at their altitude or on a flat ground; Sun Date and Time; Heights From Selected (the others read again,
one undo step, nothing changed on a failure or a cancel).

As in test_addon_block.py, the extension zip is built with Blender's own builder and installed in a temporary
user folder by a subprocess (this file run as a script), which reports JSON.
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

from test_addon_extension import MODULE, build_extension

pytestmark = [pytest.mark.blender, pytest.mark.slow]  # builds, installs and drives the extension

BRESSE = Path(__file__).resolve().parents[1].parent / "shared" / "realworld" / "ign_bresse"
POINTS = 300


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> dict:
    if not (BRESSE / "ndsm_0.5m.tif").is_file():
        pytest.skip(f"the real Bresse set is not in {BRESSE}")
    work = tmp_path_factory.mktemp("heights_addon")
    extension = build_extension(work / "aim2pc.zip")
    (work / "user").mkdir()
    out = work / "report.json"
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(work / "user"), PYTHONPATH="")
    done = subprocess.run([sys.executable, __file__, str(extension), str(work), str(out)], cwd=str(work), env=env,
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0 and out.is_file(), done.stdout[-4000:] + done.stderr[-4000:]
    return json.loads(out.read_text())


def truth() -> dict:
    return {b["name"]: b for b in json.loads((BRESSE / "buildings.json").read_text())["buildings"]}


def test_an_ndsm_gives_every_building_its_measured_heights_on_a_flat_ground(report):
    ndsm = report["ndsm"]
    assert ndsm["returned"] == ["FINISHED"], ndsm["status"]
    assert sorted(ndsm["objects"]) == ["b00", "b01", "b02", "b03", "b04"]
    known = truth()
    tops = []
    for name, obj in ndsm["objects"].items():
        assert obj["source"] == "surface" and obj["sigma"] is not None, (name, obj)
        # The solid stands at what it carries: its roof's highest vertex at the top, on a flat ground at 0.
        assert obj["z"] == 0.0 and obj["min_z"] == pytest.approx(0.0, abs=1e-6), name
        assert obj["max_z"] == pytest.approx(obj["top"], abs=0.5), name  # the solid follows the measured roof
        tops.append(obj["top"] - known[name]["roof_height_p95_m"])
    assert float(np.sqrt(np.mean(np.square(tops)))) < 0.5  # the LiDAR's own p95 (the engine's target: 0.4 m)
    # An nDSM has no ground altitude: Place at Altitude keeps them on the flat ground, and the report says why.
    assert "no ground altitudes known" in ndsm["status"][1]
    assert "heights: the surface model (5)" in ndsm["status"][1]


def test_a_dsm_with_its_terrain_places_each_building_at_its_ground_altitude(report):
    dsm = report["dsm"]
    assert dsm["returned"] == ["FINISHED"], dsm["status"]
    known = truth()
    altitudes = [obj["base_altitude"] for obj in dsm["objects"].values()]
    for name, obj in dsm["objects"].items():
        assert obj["source"] == "surface", name
        assert obj["base_altitude"] == pytest.approx(known[name]["ground_elev_m"], abs=0.3), name
        assert obj["z"] == pytest.approx(obj["base_altitude"], abs=1e-4), name  # at altitude, IGN69 metres
        assert obj["max_z"] - obj["min_z"] == pytest.approx(obj["top"], abs=0.5), name  # heights above it
    assert dsm["plane_z"] == pytest.approx(min(altitudes), abs=1e-4)  # the photo under every building
    assert "5 at their ground's altitude" in dsm["status"][1]
    flat = report["dsm_flat"]  # the same, Place at Altitude off: on a flat ground
    assert flat["returned"] == ["FINISHED"] and all(obj["z"] == 0.0 for obj in flat["objects"].values())
    assert flat["plane_z"] == 0.0


def test_a_lidar_cloud_gives_heights_and_altitudes_from_its_points(report):
    laz = report["laz"]
    assert laz["returned"] == ["FINISHED"], laz["status"]
    known = truth()
    tops = []
    for name, obj in laz["objects"].items():
        assert obj["source"] == "surface", (name, obj)
        assert obj["base_altitude"] == pytest.approx(known[name]["ground_elev_m"], abs=0.3), name
        assert obj["z"] == pytest.approx(obj["base_altitude"], abs=1e-4), name
        tops.append(obj["top"] - known[name]["roof_height_p95_m"])
    assert float(np.sqrt(np.mean(np.square(tops)))) < 0.5


def test_a_building_the_surface_model_does_not_cover_says_so_in_the_panels_words(report):
    part = report["part"]
    assert part["returned"] == ["FINISHED"], part["status"]
    assert {name for name, obj in part["objects"].items() if obj["source"] == "surface"} == {"b00", "b02", "b04"}
    for name in ("b01", "b03"):  # east of the cropped nDSM: from the next rule (here the measured neighbours)
        assert part["objects"][name]["source"] not in ("surface", "user"), name
        assert "the surface model does not cover this building" in part["objects"][name]["reason"], name
    assert not any("--" in (obj["reason"] or "") for obj in part["objects"].values())


def test_surface_model_fields_are_checked_from_the_headers(report):
    panel = report["panel"]
    assert panel["ndsm"] == ["nDSM: 200 x 124 cells of 0.5 m, EPSG:2154", False]
    assert panel["laz"][0].startswith("LiDAR cloud: 70,840 points, EPSG:2154") and not panel["laz"][1]
    assert panel["not_raster"][1] and "Cannot read" in panel["not_raster"][0]
    assert panel["kinds"] == {"laz": "LIDAR", "tif": "NDSM", "tif+terrain": "DSM"}
    assert panel["drawn"]
    refused = report["refused"]
    for key, words in (("terrain_alone", "Terrain is given without a Surface Model"),
                       ("dsm_without_terrain", "A DSM needs its Terrain"), ("bad_date", "Sun Date '2024-13-01'"),
                       ("time_without_date", "A Sun Time needs its Sun Date"),
                       ("time_and_elevation", "Sun Elevation and Sun Time")):
        assert refused[key]["unchanged"] and words in refused[key]["message"], (key, refused[key])


def test_sun_date_and_time_reach_the_engine(report):
    sun = report["sun"]
    assert sun["dated"]["returned"] == ["FINISHED"], sun["dated"]["status"]
    assert sun["dated"]["settings"]["sun_date"] == "2021-06-14" and sun["dated"]["settings"]["sun_time"] is None
    assert sun["timed"]["returned"] == ["FINISHED"], sun["timed"]["status"]
    assert sun["timed"]["settings"]["sun_time"] == "2021-06-14T10:30"
    # 10:30 UTC at 46.6 N, 5.2 E on 14 June: the sun in the south-east, about 60° up (the engine's solar position).
    assert sun["timed"]["sun"]["azimuth_deg"] == pytest.approx(140, abs=10)
    assert sun["timed"]["sun"]["elevation_deg"] == pytest.approx(60, abs=6)


def test_the_solved_sun_reads_most_of_bresse_from_the_image(report):
    """Import City Block on Bresse under the sun its LiDAR solves (124 deg, 48 deg): at least 3 of its 5 buildings
    read from the image, their tops within 1.5 m RMSE of the LiDAR's (bench.results.real_sun: 0.44 m, 5 of 5)."""
    solved = report["solved_sun"]
    assert solved["returned"] == ["FINISHED"], solved["status"]
    assert solved["sun"]["azimuth_deg"] == pytest.approx(124.0) and solved["sun"]["elevation_deg"] == pytest.approx(48.0)
    known = truth()
    read = {name: obj for name, obj in solved["objects"].items() if obj["source"] == "image"}
    assert len(read) >= 3, {name: (obj["source"], obj["reason"]) for name, obj in solved["objects"].items()}
    errors = [obj["top"] - known[name]["roof_height_p95_m"] for name, obj in read.items()]
    assert float(np.sqrt(np.mean(np.square(errors)))) < 1.5, errors


def test_reconstruct_reads_its_house_from_the_surface_model_at_its_altitude(report):
    one = report["reconstruct"]
    assert one["returned"] == ["FINISHED"], one["status"]
    house = truth()["b04"]
    assert one["source"] == "surface"
    assert one["top"] == pytest.approx(house["roof_height_p95_m"], abs=0.5)
    assert one["base_altitude"] == pytest.approx(house["ground_elev_m"], abs=0.3)
    assert one["z"] == pytest.approx(one["base_altitude"], abs=1e-4)
    assert "needs the aerial image's place" in one["plain"] and one["plain_objects"] == 0


def test_heights_from_selected_reads_the_others_again_in_one_undo_step(report):
    again = report["again"]
    # Started on the thread (the operator itself changes nothing), built when the timer saw it finish.
    assert again["started"] == ["CANCELLED"] and again["running"] == {"busy": True, "unchanged": True}
    assert again["status"][0] == "INFO" and "Read 3 buildings" in again["status"][1], again["status"]
    assert again["known_file"] == {"b00": {"eave_height": pytest.approx(3.5), "top_height": pytest.approx(6.9)},
                                   "b04": {"eave_height": pytest.approx(5.7), "top_height": pytest.approx(8.9)}}
    for name in ("b00", "b04"):  # the selected ones stay as the user set them
        assert again["after"][name] == again["before"][name], name
    others = ("b01", "b02", "b03")
    assert any(again["after"][name]["top"] != again["before"][name]["top"] for name in others), again
    assert all(again["after"][name]["source"] != "default" for name in others), again["after"]
    assert again["undone"] == again["before"] and again["redone"] == again["after"]
    sun = again["sun"] or {}  # the block's sun lamp is the sun the batch read with the known buildings
    if sun.get("azimuth_deg") is not None and sun.get("elevation_deg") is not None:
        assert again["lamp"] == {"kind": "photo", "azimuth": pytest.approx(sun["azimuth_deg"] % 360),
                                 "elevation": pytest.approx(sun["elevation_deg"])}
    else:
        assert again["lamp"] == {"kind": "overhead", "azimuth": None, "elevation": None}
    assert again["cancelled"]["unchanged"] and again["cancelled"]["status"][0] == "WARNING"
    assert again["failed"]["unchanged"] and again["failed"]["status"][0] == "ERROR"
    assert "nope.tif" in again["failed"]["status"][1]
    assert "Select buildings" in again["nothing_selected"]
    assert "Every building" in again["all_selected"]


def driver(zip_path, work, out) -> int:  # noqa: C901 - one linear script of scenarios
    import bpy
    import rasterio
    from rasterio.windows import Window

    bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
    addon = importlib.import_module(f"{MODULE}.aim2pc_addon")
    jobs = addon.common.jobs
    bpy.ops.ed.undo_push(message="driver start")
    work = Path(work)
    image, footprints = str(BRESSE / "image.tif"), str(BRESSE / "footprints.geojson")
    result: dict = {}

    def status():
        return [jobs.status.level, jobs.status.text]

    def snapshot():
        return {name: sorted(item.name for item in getattr(bpy.data, name))
                for name in ("objects", "meshes", "collections")}

    # Blender keeps an operator's last values for those a call leaves out: every call gives these.
    unset = {"surface_model": "", "terrain": "", "surface_kind": "AUTO", "at_altitude": False, "sun_date": "",
             "sun_time": "", "sun_elevation": 0.0, "sun_azimuth": -1.0, "limit": 0}

    def call(folder, **kwargs):
        try:
            return sorted(bpy.ops.aim2pc.import_block("EXEC_DEFAULT", True, image=image, footprints=footprints,
                                                      id_field="name", points=POINTS, merge="SEPARATE",
                                                      directory=str(work / folder), **{**unset, **kwargs}))
        except RuntimeError as error:
            return [f"raised: {error}"]

    def latest_block():
        return sorted((c for c in bpy.data.collections if c.name.startswith("Block")), key=lambda c: c.name)[-1]

    def buildings(collection):
        found = {}
        for obj in collection.objects:
            if obj.get("aim2pc_id") is None:
                continue
            z = np.array([(obj.matrix_world @ v.co).z for v in obj.data.vertices])
            found[obj["aim2pc_id"]] = {"source": obj["aim2pc_height_source"], "eave": obj["aim2pc_eave_height"],
                                       "top": obj["aim2pc_top_height"], "sigma": obj.get("aim2pc_top_sigma"),
                                       "reason": obj.get("aim2pc_height_reason"),
                                       "base_altitude": obj.get("aim2pc_base_altitude"), "z": obj.location.z,
                                       "min_z": float(z.min()), "max_z": float(z.max())}
        return found

    def imported(folder, **kwargs):
        returned = call(folder, **kwargs)
        entry = {"returned": returned, "status": status()}
        if returned == ["FINISHED"]:
            block = latest_block()
            entry["objects"] = buildings(block)
            entry["plane_z"] = next(o for o in block.objects if o.name.endswith("orthophoto")).location.z
            record = json.loads((work / folder / "buildings" / "b00.json").read_text())
            entry["settings"] = record["settings"]
            entry["sun"] = json.loads((work / folder / "manifest.json").read_text()).get("sun")
        return entry

    # An nDSM (heights alone): measured heights, on a flat ground even with Place at Altitude.
    result["ndsm"] = imported("ndsm", surface_model=str(BRESSE / "ndsm_0.5m.tif"), at_altitude=True)
    # A DSM with its Terrain: each at its ground's altitude, or all on a flat ground.
    dsm = {"surface_model": str(BRESSE / "dsm_0.5m.tif"), "terrain": str(BRESSE / "dtm_0.5m.tif")}
    result["dsm"] = imported("dsm", at_altitude=True, **dsm)
    result["dsm_flat"] = imported("dsm", **dsm)
    # The LiDAR cloud (LAZ), its kind from the extension: heights and ground altitudes from its points.
    result["laz"] = imported("laz", surface_model=str(next(BRESSE.glob("*.laz"))), at_altitude=True)
    # An nDSM that covers the west half of the block only.
    part = work / "ndsm_west.tif"
    with rasterio.open(BRESSE / "ndsm_0.5m.tif") as source:
        window = Window(0, 0, 100, source.height)  # x < 870250
        profile = dict(source.profile, width=100, transform=source.window_transform(window))
        with rasterio.open(part, "w", **profile) as target:
            target.write(source.read(window=window))
    result["part"] = imported("part", surface_model=str(part))

    # The panel's checks, from the headers alone, and its draw() with every field.
    surface = importlib.import_module(f"{MODULE}.aim2pc_addon.common.surface")
    laz = next(BRESSE.glob("*.laz"))
    not_raster = work / "not_a_raster.tif"
    not_raster.write_text("this is no GeoTIFF")
    panel = {"ndsm": list(surface.describe_surface(str(BRESSE / "ndsm_0.5m.tif"), "NDSM")),
             "laz": list(surface.describe_surface(str(laz), "LIDAR")),
             "not_raster": list(surface.describe_surface(str(not_raster), "NDSM")),
             "kinds": {"laz": surface.surface_kind("AUTO", str(laz), ""),
                       "tif": surface.surface_kind("AUTO", "x.tif", ""),
                       "tif+terrain": surface.surface_kind("AUTO", "x.tif", "y.tif")}}
    settings = bpy.context.scene.aim2pc_block
    settings.surface_model, settings.terrain = dsm["surface_model"], dsm["terrain"]

    class Layout:  # a UILayout's calls, recorded (no window in the bpy module to draw into)
        def __init__(self):
            self.props = []

        def __getattr__(self, name):
            return lambda *args, **kwargs: self if name in ("column", "row", "box") else \
                self.props.append(args[1]) if name == "prop" else None

    layout = Layout()
    surface.draw_surface_model(layout, settings)
    panel["drawn"] = layout.props == ["surface_model", "surface_kind", "terrain", "at_altitude"]
    result["panel"] = panel

    refused = {}
    for key, kwargs in (("terrain_alone", {"terrain": dsm["terrain"]}),
                        ("dsm_without_terrain", {"surface_model": dsm["surface_model"], "surface_kind": "DSM"}),
                        ("bad_date", {"sun_date": "2024-13-01"}), ("time_without_date", {"sun_time": "10:30"}),
                        ("time_and_elevation", {"sun_date": "2021-06-14", "sun_time": "10:30",
                                                "sun_elevation": 40.0})):
        before = snapshot()
        returned = call(f"refused_{key}", **kwargs)
        refused[key] = {"message": returned[0], "unchanged": snapshot() == before}
    result["refused"] = refused

    # The sun solved from the set's LiDAR (../shared/realworld/README.md), given as the panel's Sun fields.
    result["solved_sun"] = imported("solved_sun", sun_azimuth=124.0, sun_elevation=48.0)

    # Sun Date alone, and with its Time.
    result["sun"] = {"dated": imported("dated", sun_date="2021-06-14", limit=1),
                     "timed": imported("timed", sun_date="2021-06-14", sun_time="10:30", limit=1)}

    # Reconstruct one house (b04: its crop of the orthophoto as a GeoTIFF, its mask) with the DSM and Terrain.
    crop = work / "b04.tif"
    left, top, right, bottom = truth()["b04"]["crop_px"]
    with rasterio.open(image) as source:
        window = Window(left, top, right - left, bottom - top)
        profile = dict(source.profile, width=right - left, height=bottom - top,
                       transform=source.window_transform(window))
        with rasterio.open(crop, "w", **profile) as target:
            target.write(source.read(window=window))
    one = bpy.data.scenes.new("One")
    settings = one.aim2pc
    settings.image, settings.mask, settings.points = str(crop), str(BRESSE / "crops" / "b04_mask.png"), POINTS
    settings.surface_model, settings.terrain, settings.at_altitude = dsm["surface_model"], dsm["terrain"], True
    with bpy.context.temp_override(scene=one):
        returned = sorted(bpy.ops.aim2pc.reconstruct("EXEC_DEFAULT", True))
    cloud = next(obj for obj in one.objects if obj.name.endswith("cloud"))
    plain = bpy.data.scenes.new("Plain")
    plain.aim2pc.image, plain.aim2pc.surface_model = str(BRESSE / "crops" / "b04.png"), str(part)
    with bpy.context.temp_override(scene=plain):
        try:
            refused = sorted(bpy.ops.aim2pc.reconstruct("EXEC_DEFAULT", True))[0]
        except RuntimeError as error:
            refused = str(error)
    result["reconstruct"] = {"returned": returned, "status": status(), "source": cloud["aim2pc_height_source"],
                             "top": cloud["aim2pc_top_height"], "base_altitude": cloud.get("aim2pc_base_altitude"),
                             "z": cloud.location.z, "plain": refused, "plain_objects": len(plain.objects)}

    # Heights From Selected: the block with no surface model (every building the default), two set by hand.
    scene = bpy.data.scenes.new("Again")
    with bpy.context.temp_override(scene=scene):
        returned = call("again")
    block = next(c for c in scene.collection.children if c.name.startswith("Block"))
    objects = {obj["aim2pc_id"]: obj.name for obj in block.objects if obj.get("aim2pc_id")}

    def heights_now():
        return {building: {key: value for key, value in found.items() if key in ("source", "eave", "top", "max_z")}
                for building, found in buildings(bpy.data.collections[block_name]).items()}

    def from_selected(selected):
        chosen = [bpy.data.objects[objects[name]] for name in selected]
        active = chosen[0] if chosen else next(o for o in bpy.data.collections[block_name].objects
                                               if o.name.endswith("orthophoto"))
        with bpy.context.temp_override(scene=bpy.data.scenes["Again"], active_object=active,
                                       selected_objects=chosen):
            try:
                return sorted(bpy.ops.aim2pc.heights_from_selected("EXEC_DEFAULT", True))
            except RuntimeError as error:
                return [f"raised: {error}"]

    block_name = block.name
    again = {"import": returned}
    for name, eave, top in (("b00", 3.5, 6.9), ("b04", 5.7, 8.9)):
        obj = bpy.data.objects[objects[name]]
        with bpy.context.temp_override(scene=scene, active_object=obj, selected_objects=[obj]):
            bpy.ops.aim2pc.set_heights("EXEC_DEFAULT", True, eave_height=eave, top_height=top)
    before = heights_now()
    again["before"] = before
    again["nothing_selected"] = from_selected([])[0]
    again["all_selected"] = from_selected(list(objects))[0]

    # Cancelled after the first batch, and failing (the orthophoto gone): the scene as it was.
    def cancel_soon(job):
        if job.step >= 1:
            jobs.cancel()

    jobs.listeners.append(cancel_soon)
    from_selected(["b00", "b04"])
    jobs.listeners.remove(cancel_soon)
    again["cancelled"] = {"status": status(), "unchanged": heights_now() == before}
    block = bpy.data.collections[block_name]
    stored = block["aim2pc_block_request"]
    block["aim2pc_block_request"] = json.dumps(dict(json.loads(stored), image=str(work / "nope.tif")))
    from_selected(["b00", "b04"])
    again["failed"] = {"status": status(), "unchanged": heights_now() == before}
    bpy.data.collections[block_name]["aim2pc_block_request"] = stored

    # On the worker thread, as from the panel: nothing changes until the timer builds it as its own undo step.
    bpy.ops.ed.undo_push(message="before Heights From Selected")
    jobs.FORCE_ASYNC = True
    again["started"] = from_selected(["b00", "b04"])
    again["running"] = {"busy": jobs.busy(), "unchanged": heights_now() == before}
    deadline = time.monotonic() + 300
    while jobs.busy() and time.monotonic() < deadline:
        jobs.poll()
        time.sleep(0.02)
    jobs.FORCE_ASYNC = False
    again["status"] = status()
    again["after"] = heights_now()
    request = json.loads(bpy.data.collections[block_name]["aim2pc_block_request"])
    again["known_file"] = json.loads(Path(request["known_heights"]).read_text())
    lamp = next(obj for obj in bpy.data.collections[block_name].objects if obj.get("aim2pc_sun"))
    again["lamp"] = {"kind": lamp["aim2pc_sun"], "azimuth": lamp.get("aim2pc_sun_azimuth"),
                     "elevation": lamp.get("aim2pc_sun_elevation")}
    again["sun"] = json.loads((work / "again" / "manifest.json").read_text()).get("sun")
    bpy.ops.ed.undo()
    again["undone"] = heights_now()
    bpy.ops.ed.redo()
    again["redone"] = heights_now()
    result["again"] = again
    Path(out).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(driver(*sys.argv[1:4]))
