"""Heights from the image: the shadow reader, the sun solved from a block's shadows, the solar position, and
the rule (user, attributes, image, default) recorded per building, through reconstruct and batch.

The fixture ``tests/data/shadow_block`` holds ten buildings the Blender generator rendered under one sun
(azimuth 137, elevation 35 degrees; ``tests/data/shadow_block/make.sh``), with their true heights."""
import json
from datetime import datetime, timezone

import cv2
import numpy as np
import pytest

from helpers import REPO, run_engine_cli
from bench.results.heights import compose_block
from engine.errors import EngineError
from engine.heights.rule import building_heights, roof_half_span
from engine.heights.rule import ImageReading
from engine.heights.shadows import Sun, read_shadow, solve_sun_azimuth
from engine.heights.sun import solar_position

FIXTURE = REPO / "tests" / "data" / "shadow_block"
TRUTH = json.loads((FIXTURE / "truth.json").read_text())
SUN = Sun(137.0, 35.0)


def building(name):
    rgb = cv2.cvtColor(cv2.imread(str(FIXTURE / f"{name}.jpg")), cv2.COLOR_BGR2RGB)
    return rgb, cv2.imread(str(FIXTURE / f"{name}_mask.png"), cv2.IMREAD_GRAYSCALE) > 127


def test_a_generated_building_with_a_known_sun_gets_its_heights_within_10_percent_from_its_shadow():
    name = "syn44_000000"  # a gable roof: eave 6.84 m, top 9.67 m, at 0.40 m per pixel
    rgb, mask = building(name)
    truth = TRUTH[name]
    reading = read_shadow(rgb, mask, truth["gsd_m"], SUN)
    assert reading.reason is None and reading.rays > 20
    assert reading.eave == pytest.approx(truth["eave_m"], rel=0.10)
    assert reading.top == pytest.approx(truth["top_m"], rel=0.10)
    assert 0 < reading.eave_sigma < 1.0 and reading.top_sigma >= reading.eave_sigma


def test_the_sun_azimuth_solved_from_a_generated_block_of_ten_buildings_is_within_5_degrees():
    crops, masks = zip(*(building(name) for name in TRUTH))
    fit = solve_sun_azimuth(crops, masks, [TRUTH[name]["gsd_m"] for name in TRUTH])
    assert fit.buildings == 10
    assert abs((fit.azimuth_deg - 137.0 + 180.0) % 360.0 - 180.0) < 5.0


def test_an_image_with_no_visible_shadow_falls_back_to_the_default_with_the_reason():
    rng = np.random.default_rng(0)
    rgb = (np.array([70, 122, 78]) + rng.normal(0, 6, (120, 140, 1))).clip(0, 255).astype(np.uint8)  # lawn
    mask = np.zeros((120, 140), bool)
    mask[40:80, 45:100] = True
    rgb[mask] = (180, 90, 70)  # a roof on lit lawn, nothing darker around it: overcast
    reading = read_shadow(rgb, mask, 0.2, SUN)
    assert reading.eave is None and "no dark band" in reading.reason
    heights = building_heights(roof_half_span(mask, 0.2), image=reading)
    assert heights.source == "default" and heights.reason == reading.reason
    assert (heights.eave, heights.eave_sigma) == (6.0, None)


def shadow_on_a_neighbour():
    """A 6 m eave's shadow (45° sun from the south: 30 px at 0.2 m/px) on lawn, two thirds of it falling on a
    neighbour's lit roof 15 px away: (rgb, the building's mask, the neighbour's)."""
    rng = np.random.default_rng(0)
    rgb = (np.array([70, 122, 78]) + rng.normal(0, 6, (220, 200, 1))).clip(0, 255).astype(np.uint8)
    mask, neighbour = np.zeros((220, 200), bool), np.zeros((220, 200), bool)
    mask[130:170, 40:160] = True
    neighbour[40:115, 30:125] = True
    rgb[100:130, 40:160] = (25, 40, 28)
    rgb[neighbour], rgb[mask] = (190, 150, 140), (180, 90, 70)
    return rgb, mask, neighbour


def test_a_shadow_that_runs_into_a_neighbour_is_read_where_it_falls_on_the_ground():
    rgb, mask, neighbour = shadow_on_a_neighbour()
    alone = read_shadow(rgb, mask, 0.2, Sun(180.0, 45.0))
    beside = read_shadow(rgb, mask, 0.2, Sun(180.0, 45.0), others=neighbour)
    assert alone.eave < 4.0  # the neighbour's roof, lit, reads as the shadow's end
    assert beside.eave == pytest.approx(6.0, rel=0.05) and beside.rays < alone.rays
    everywhere_north = np.zeros_like(mask)
    everywhere_north[:130] = True
    covered = read_shadow(rgb, mask, 0.2, Sun(180.0, 45.0), others=everywhere_north)
    assert covered.eave is None and "neighbouring building" in covered.reason


def test_batch_reads_a_shadow_past_the_other_footprints(tmp_path):
    from engine.geo.orthophoto import write_geotiff

    rgb, mask, neighbour = shadow_on_a_neighbour()
    gsd, left, top = 0.2, 870000.0, 6600000.0
    write_geotiff(tmp_path / "pair.tif", rgb, (gsd, 0.0, left, 0.0, -gsd, top), "EPSG:2154")

    def feature(name, rows, cols):
        (r0, r1), (c0, c1) = rows, cols
        ring = [[left + c * gsd, top - r * gsd] for c, r in ((c0, r0), (c1, r0), (c1, r1), (c0, r1), (c0, r0))]
        return {"type": "Feature", "id": name, "properties": {}, "geometry": {"type": "Polygon",
                                                                            "coordinates": [ring]}}

    (tmp_path / "pair.geojson").write_text(json.dumps({
        "type": "FeatureCollection", "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::2154"}},
        "features": [feature("house", (130, 170), (40, 160)), feature("neighbour", (40, 115), (30, 125))]}))
    done = run_engine_cli("batch", "--image", tmp_path / "pair.tif", "--footprints", tmp_path / "pair.geojson",
                          "--out", tmp_path / "out", "--points", 200, "--workers", 1, "--sun-azimuth", 180,
                          "--sun-elevation", 45, "--quiet")
    assert done.returncode == 0, done.stderr
    entries = {entry["id"]: entry for entry in json.loads((tmp_path / "out" / "manifest.json").read_text())["buildings"]}
    assert entries["house"]["height_source"] == "image"
    assert entries["house"]["eave_height"] == pytest.approx(6.0, rel=0.05)


def test_the_sun_on_the_wrong_side_finds_no_shadow_there():
    rgb, mask = building("syn44_000000")
    reading = read_shadow(rgb, mask, TRUTH["syn44_000000"]["gsd_m"], Sun(317.0, 35.0))
    assert reading.reason is not None and reading.eave is None


def test_the_rule_is_user_then_attributes_then_image_then_default_and_each_building_records_which():
    image = ImageReading(eave=7.5, top=10.0, eave_sigma=0.3, top_sigma=0.8, rays=40)
    half_span = 5.0
    assert building_heights(half_span, eave=4.0, image=image).source == "user"
    by_attributes = building_heights(half_span, attributes={"height": "12"}, image=image)
    assert (by_attributes.source, by_attributes.ridge) == ("attributes", 12.0)
    by_image = building_heights(half_span, image=image)
    assert (by_image.source, by_image.eave, by_image.ridge, by_image.eave_sigma) == ("image", 7.5, 10.0, 0.3)
    assert by_image.as_dict()["top_sigma"] == 0.8 and by_image.reason is None
    flat = building_heights(half_span, attributes={"roof:shape": "flat"}, image=image)
    assert (flat.source, flat.ridge) == ("image", 7.5)
    unknown_sun = building_heights(half_span, image_reason="heights from the image need the sun's elevation")
    assert (unknown_sun.source, unknown_sun.reason) == ("default", "heights from the image need the sun's elevation")
    assert building_heights(half_span).reason is None  # the image not consulted: nothing to explain


def test_the_solar_position_matches_the_nrel_spa_reference():
    # Reda & Andreas (2004), NREL/TP-560-34302, Table A4.1: Golden, Colorado, 2003-10-17 12:30:30 local (UTC-7):
    # zenith 50.11162 deg (with refraction), azimuth 194.34024 deg.
    azimuth, elevation = solar_position(datetime(2003, 10, 17, 19, 30, 30, tzinfo=timezone.utc), 39.742476,
                                        -105.1786)
    assert azimuth == pytest.approx(194.34024, abs=0.02)
    assert elevation == pytest.approx(90.0 - 50.11162, abs=0.02)


def test_the_images_metadata_tells_the_sun_after_the_users_flags():
    from types import SimpleNamespace

    from engine.heights.sun import given_sun, metadata_sun

    maxar = {"IMD:IMAGE_1.meanSunAz": " 154.3;", "IMD:IMAGE_1.meanSunEl": "41.2;",
             "IMD:IMAGE_1.firstLineTime": "2013-05-30T10:43:39.123456Z;", "TIFFTAG_DATETIME": "2020:01:01 03:00:00"}
    told = metadata_sun(maxar)
    assert (told["azimuth_deg"], told["elevation_deg"]) == (154.3, 41.2)
    assert told["time"] == datetime(2013, 5, 30, 10, 43, 39, 123456, tzinfo=timezone.utc)
    assert metadata_sun({"TIFFTAG_DATETIME": "2020:01:01 12:00:00", "SUN_ELEVATION": "95"}) == \
        {"azimuth_deg": None, "elevation_deg": None, "time": None}  # a file's time, an elevation out of range

    def flags(**given):
        return SimpleNamespace(**{"sun_azimuth": None, "sun_elevation": None, "sun_time": None, "latitude": None,
                                  "longitude": None, "heights": None, **given})

    centre, crs = (870000.0, 6600000.0), "EPSG:2154"
    sun = given_sun(flags(sun_elevation=30.0), crs, centre, maxar)
    assert (sun["elevation_deg"], sun["elevation_from"], sun["azimuth_deg"], sun["azimuth_from"]) == \
        (30.0, "user", 154.3, "metadata")
    dated = given_sun(flags(), crs, centre, {"IMAGERY:ACQUISITIONDATETIME": "2021-06-14 10:32:00"})
    expected = solar_position(datetime(2021, 6, 14, 10, 32, tzinfo=timezone.utc), dated["latitude"],
                              dated["longitude"])
    assert (dated["azimuth_deg"], dated["elevation_deg"]) == expected
    assert dated["elevation_from"] == dated["azimuth_from"] == "metadata time"
    assert given_sun(flags(), crs, centre, {"ACQUISITIONDATETIME": "2021-06-14 23:00:00"})["elevation_deg"] is None
    with pytest.raises(EngineError, match="--heights image needs the sun's elevation"):
        given_sun(flags(heights="image"), crs, centre, {})


def test_batch_takes_the_sun_from_the_geotiffs_metadata(tmp_path):
    from engine.geo.orthophoto import read_orthophoto, write_geotiff

    image, footprints = compose_block(FIXTURE, tmp_path)
    photo = read_orthophoto(image)
    write_geotiff(image, photo.rgb, photo.transform, photo.crs, tags={"SUN_AZIMUTH": "137.0", "SUN_ELEVATION": "35.0"})
    done = run_engine_cli("batch", "--image", image, "--footprints", footprints, "--out", tmp_path / "out",
                          "--points", 200, "--workers", 1, "--limit", 3, "--quiet")
    assert done.returncode == 0, done.stderr
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["sun"]["heights"] == "image"
    assert (manifest["sun"]["azimuth_from"], manifest["sun"]["elevation_from"]) == ("metadata", "metadata")
    assert any(entry["height_source"] == "image" for entry in manifest["buildings"])


def test_bad_reader_inputs_are_one_clear_error():
    rgb, mask = building("syn44_000000")
    with pytest.raises(EngineError, match="elevation"):
        read_shadow(rgb, mask, 0.4, Sun(137.0, None))
    with pytest.raises(EngineError, match="crop's size"):
        read_shadow(rgb, mask[1:], 0.4, SUN)
    with pytest.raises(EngineError, match="other buildings' mask"):
        read_shadow(rgb, mask, 0.4, SUN, others=mask[1:])


def test_conflicting_sun_options_are_refused_naming_the_flag(tmp_path):
    done = run_engine_cli("reconstruct", FIXTURE / "syn44_000000.jpg", "--gsd", 0.4, "--heights", "image",
                          "--out", tmp_path / "x.ply")
    assert done.returncode == 2 and "--heights image needs the sun's elevation" in done.stderr
    done = run_engine_cli("reconstruct", FIXTURE / "syn44_000000.jpg", "--gsd", 0.4, "--sun-elevation", 95,
                          "--out", tmp_path / "x.ply")
    assert done.returncode == 2 and "--sun-elevation must lie between 0 and 90" in done.stderr


@pytest.mark.slow
def test_reconstruct_takes_its_heights_from_the_shadow_and_says_so(tmp_path):
    name = "syn44_000000"
    out = tmp_path / "house.ply"
    command = ("reconstruct", FIXTURE / f"{name}.jpg", "--mask", FIXTURE / f"{name}_mask.png", "--gsd",
               TRUTH[name]["gsd_m"], "--sun-elevation", 35, "--points", 500, "--steps", 0, "--out", out)
    done = run_engine_cli(*command)  # the default: the reading as the shadow gives it
    assert done.returncode == 0, done.stderr
    assert "from image (shadow)" in done.stdout and "±" in done.stdout
    from engine.core.files import read_ply

    points, _ = read_ply(out)
    assert points[:, 2].max() == pytest.approx(TRUTH[name]["top_m"], rel=0.10)
    # the learned correction moves the reading, with the roof's shading, and says so
    corrected = run_engine_cli(*command, "--height-correction", "learned")
    assert corrected.returncode == 0 and "from image (shadow+shading+correction)" in corrected.stdout


@pytest.mark.slow
def test_batch_solves_one_sun_for_the_block_and_records_each_buildings_source(tmp_path):
    image, footprints = compose_block(FIXTURE, tmp_path)
    out = tmp_path / "out"
    done = run_engine_cli("batch", "--image", image, "--footprints", footprints, "--out", out, "--points", 200,
                          "--workers", 1, "--sun-elevation", 35, "--quiet")
    assert done.returncode == 0, done.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    sun = manifest["sun"]
    assert sun["azimuth_from"] == "image" and abs(sun["azimuth_deg"] - 137.0) < 5.0
    assert sun["elevation_from"] == "user" and sun["heights"] == "image"
    entries = {entry["id"]: entry for entry in manifest["buildings"]}
    by_image = [entry for entry in entries.values() if entry["height_source"] == "image"]
    assert len(by_image) >= 7 and all(entry["eave_sigma"] > 0 for entry in by_image)
    for entry in entries.values():
        assert entry["height_source"] in ("image", "default")
        assert (entry["height_reason"] is None) == (entry["height_source"] == "image")


@pytest.mark.slow
def test_batch_records_attributes_before_the_image_and_the_fallback_with_its_reason_where_no_shadow_shows(tmp_path):
    import sys

    sys.path.insert(0, str(REPO / "examples"))
    from make_block import make_block  # noqa: E402 - procedural houses on a lawn, drawn with no shadows

    block = make_block(tmp_path / "block", count=4)
    out = tmp_path / "out"
    done = run_engine_cli("batch", "--image", block["tif"], "--footprints", block["geojson"], "--out", out,
                          "--points", 200, "--workers", 1, "--sun-azimuth", 200, "--sun-elevation", 40, "--quiet")
    assert done.returncode == 0, done.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["sun"]["heights"] == "image" and manifest["sun"]["azimuth_from"] == "user"
    houses = {house["id"]: house for house in block["houses"]}
    for entry in manifest["buildings"]:
        attributes = houses[entry["id"]]["attributes"]
        if attributes.get("height") or attributes.get("building:levels"):
            assert (entry["height_source"], entry["height_reason"]) == ("attributes", None)
        else:
            # the image read no shadow, so the fallback decides: the buildings known by their attributes
            assert entry["height_source"] == "neighbours" and "no dark band" in entry["height_reason"], entry


def test_the_generators_whole_shadow_crop_holds_every_shadow_and_changes_nothing_else():
    """``--whole-shadow`` (Options.whole_shadow) grows each crop on the shadow's side until the shadow of the
    building's every corner, cast on the ground, is inside; the building and its scene are what the same
    seed draws without it, and a single --sun-azimuth puts every sun there."""
    from dataclasses import replace

    from engine.data import synthetic

    for index in range(200):
        seed = synthetic.building_seed(9, index)
        plain = synthetic.sample_spec(seed, synthetic.Options())
        spec = synthetic.sample_spec(seed, synthetic.Options(whole_shadow=True))
        assert replace(spec, crop=plain.crop) == plain
        top = synthetic.roof_levels(spec)["top_m"]
        corners = np.vstack([vertices for vertices, _ in synthetic.building_solids(spec)[0]])
        angle = np.radians(spec.yaw_deg)
        turn = np.array([[np.cos(angle), np.sin(angle)], [-np.sin(angle), np.cos(angle)]])
        azimuth, reach = np.radians(spec.sun_azimuth_deg), top / np.tan(np.radians(spec.sun_elevation_deg))
        tips = corners[:, :2] @ turn + reach * np.array([-np.sin(azimuth), -np.cos(azimuth)])
        crop = spec.crop
        right, bottom = crop["left"] + crop["width"] * spec.gsd_m, crop["top"] - crop["height"] * spec.gsd_m
        assert (tips[:, 0] >= crop["left"]).all() and (tips[:, 0] <= right).all()
        assert (tips[:, 1] <= crop["top"]).all() and (tips[:, 1] >= bottom).all()
    one_sun = synthetic.Options(sun_azimuth_deg=(137.0, 137.0), sun_elevation_deg=(35.0, 35.0))
    assert {(synthetic.sample_spec(seed, one_sun).sun_azimuth_deg, synthetic.sample_spec(seed, one_sun)
             .sun_elevation_deg) for seed in range(5)} == {(137.0, 35.0)}


def test_the_learned_correction_is_data_and_moves_a_flat_roofs_top_towards_its_eave():
    """The shipped height correction (engine/models/aim2pc/height_correction.pt, bench/experiments/height_correction.py): tensors and lists that
    weights_only loading takes; on the fixture's flat roof, whose shadow cannot tell it from a roof less steep
    than the sun (the reader gives it the default's rise), the correction brings the top nearer the truth;
    the same building at half the zoom is corrected alike (no input depends on the pixel size)."""
    import torch

    from engine.heights.correction import FEATURES, HeightCorrection
    from engine.nets.checkpoints import load_roofnet, shipped

    data = torch.load(shipped("height_correction"), weights_only=True)
    assert data["features"] == list(FEATURES) and len(data["members"]) == 5
    name = "syn44_000002"  # flat: eave 3.41 m, top 4.49 m (its parapet), at 0.48 m per pixel
    rgb, mask = building(name)
    truth, gsd = TRUTH[name], TRUTH[name]["gsd_m"]
    reading = read_shadow(rgb, mask, gsd, SUN)
    correction, roofnet = HeightCorrection(), load_roofnet()
    corrected = correction.apply(reading, rgb, mask, gsd, SUN, roofnet)
    assert corrected.corrected and corrected.top >= corrected.eave
    assert corrected.cues == "shadow+shading+correction" and corrected.shading_pitch_deg <= 5.0  # it reads flat
    assert abs(corrected.top - truth["top_m"]) < abs(reading.top - truth["top_m"])
    large = cv2.resize(rgb, None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR)
    large_mask = cv2.resize(mask.astype(np.uint8), None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST) > 0
    again = correction.apply(read_shadow(large, large_mask, gsd / 2, SUN), large, large_mask, gsd / 2, SUN, roofnet)
    assert again.top == pytest.approx(corrected.top, rel=0.05) and again.eave == pytest.approx(corrected.eave, rel=0.05)
    unread = ImageReading(None, None, reason="no dark band")
    assert correction.apply(unread, rgb, mask, gsd, SUN, roofnet) is unread
