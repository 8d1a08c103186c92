"""Heights from what the block knows: the buildings whose heights are known (``--known-heights``, attributes)
calibrate the sun's elevation from their shadows and inform their unknown neighbours; a date without a time
gives the elevation from the shadows' azimuth; the default reads the footprint (a shed, an annex)."""
import json
import math
from datetime import datetime, timezone

import cv2
import numpy as np
import pytest

from helpers import run_engine_cli
from bench.results.known_heights import block_heights as known_block_heights
from engine.errors import EngineError
from engine.geo.footprints import read_footprints
from engine.geo.orthophoto import read_orthophoto, write_geotiff
from engine.heights.calibrate import read_known_heights
from engine.heights.neighbours import KnownBuilding, neighbour_heights
from engine.heights.rule import Fallback, building_heights, footprint_default
from engine.heights.sun import date_sun, solar_position
from engine.settings import BatchSettings, SettingError

SUN = (140.0, 40.0)  # azimuth, elevation: the drawn block's
GSD = 0.25
LEFT, TOP = 870000.0, 6600000.0  # EPSG:2154, metres


def draw_block(folder, count=10, seed=0, sun=SUN):
    """Flat-roofed boxes of 3 to 12 m on a lawn, each casting its shadow (its footprint swept along the sun's
    shadow direction by its height / tan(elevation)), as a GeoTIFF with its footprints: (tif, geojson, each
    building's height by id)."""
    rng = np.random.default_rng(seed)
    columns, cell = 5, 32.0
    height, width = int(2 * cell / GSD) + 40, int(columns * cell / GSD) + 40
    image = (np.array([70, 122, 78], np.float32) + rng.normal(0, 6, (height, width, 1))).clip(0, 255)
    along = np.array([-math.sin(math.radians(sun[0])), math.cos(math.radians(sun[0]))])
    boxes = []
    for number in range(count):
        row, column = divmod(number, columns)
        half = np.array([rng.uniform(8, 16), rng.uniform(7, 12)]) / 2 / GSD
        centre = np.array([(column + 0.5) * cell / GSD + 20, (row + 0.5) * cell / GSD + 20])
        corners = centre + half * np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]])
        metres = float(rng.uniform(3, 12))
        cast = corners + along * metres / math.tan(math.radians(sun[1])) / GSD
        shadow = np.zeros((height, width), np.uint8)
        cv2.fillPoly(shadow, [np.round(cv2.convexHull(np.concatenate([corners, cast]).astype(np.float32))[:, 0]
                                       * 16).astype(np.int32)], 1, shift=4)
        image[shadow.astype(bool)] *= 0.45
        boxes.append((f"B{number:02d}", corners, metres))
    features = []
    for name, corners, _ in boxes:
        roof = np.zeros((height, width), np.uint8)
        cv2.fillPoly(roof, [np.round(corners * 16).astype(np.int32)], 1, shift=4)
        image[roof.astype(bool)] = (180, 90, 70)
        ring = [[LEFT + x * GSD, TOP - y * GSD] for x, y in corners]
        features.append({"type": "Feature", "id": name, "properties": {"roof:shape": "flat"},
                         "geometry": {"type": "Polygon", "coordinates": [ring + ring[:1]]}})
    folder.mkdir(parents=True, exist_ok=True)
    write_geotiff(folder / "block.tif", image.astype(np.uint8), (GSD, 0.0, LEFT, 0.0, -GSD, TOP), "EPSG:2154")
    (folder / "block.geojson").write_text(json.dumps({
        "type": "FeatureCollection", "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::2154"}},
        "features": features}))
    return folder / "block.tif", folder / "block.geojson", {name: metres for name, _, metres in boxes}


def block_heights(image, footprints, settings, known):
    """What batch gives each building's heights (its planning, the block's cues and knowledge, each building's
    reading; not the networks, which the heights do not depend on): (heights by id, the block's cues)."""
    photo = read_orthophoto(image)
    return known_block_heights({"photo": photo, "found": read_footprints(footprints, photo.crs, None)}, settings,
                               known)


def angle_apart(a, b):
    return abs((a - b + 180.0) % 360.0 - 180.0)


def test_a_drawn_block_with_half_its_heights_known_solves_the_sun_within_3_degrees_and_reads_the_rest_within_10_percent(
        tmp_path):
    image, footprints, truth = draw_block(tmp_path)
    known = {name: (metres, metres) for name, metres in list(truth.items())[::2]}
    heights, cues = block_heights(image, footprints, BatchSettings(height_correction="none"), known)
    assert angle_apart(cues.sun.azimuth_deg, SUN[0]) < 3.0 and abs(cues.sun.elevation_deg - SUN[1]) < 3.0
    assert cues.sun_facts["elevation_from"] == "5 known buildings" and cues.sun_facts["calibrating_buildings"] == 5
    for name, metres in truth.items():
        if name in known:
            assert heights[name].source == "user" and heights[name].eave == metres
        else:
            assert heights[name].source == "image"
            assert heights[name].eave == pytest.approx(metres, rel=0.10)
    # without them, the elevation is unknown: no building is read from the image
    alone, cues = block_heights(image, footprints, BatchSettings(height_correction="none"), {})
    assert cues.sun is None and {item.source for item in alone.values()} == {"default"}


def test_the_users_elevation_wins_over_the_known_buildings(tmp_path):
    image, footprints, truth = draw_block(tmp_path)
    known = {name: (metres, metres) for name, metres in list(truth.items())[::2]}
    _, cues = block_heights(image, footprints, BatchSettings(sun_elevation=55.0, height_correction="none"), known)
    assert cues.sun.elevation_deg == 55.0 and cues.sun_facts["elevation_from"] == "user"


def test_unknown_buildings_fall_back_on_their_known_neighbours_not_the_fixed_default(tmp_path):
    image, footprints, truth = draw_block(tmp_path)
    known = {name: (metres, metres) for name, metres in list(truth.items())[::2]}
    heights, _ = block_heights(image, footprints, BatchSettings(heights="default"), known)
    low, high = min(truth[name] for name in known), max(truth[name] for name in known)
    for name in set(truth) - set(known):
        reading = heights[name]
        assert reading.source == "neighbours" and "5 known buildings" in reading.reason
        assert low <= reading.eave <= high and reading.eave_sigma >= 0.5
    # nearer and more alike weighs more; with none known, the default's
    default = Fallback(6.0, 8.0)
    near = KnownBuilding("near", (10.0, 0.0), 100.0, 3.0, 4.0)
    far = KnownBuilding("far", (400.0, 0.0), 100.0, 12.0, 14.0)
    unlike = KnownBuilding("unlike", (10.0, 0.0), 2000.0, 12.0, 14.0)
    assert neighbour_heights((0.0, 0.0), 100.0, [near, far], default).eave < 4.0
    assert neighbour_heights((0.0, 0.0), 100.0, [near, unlike], default).eave < 4.5
    assert neighbour_heights((0.0, 0.0), 100.0, [far], default).eave == pytest.approx(6.0, abs=0.1)
    assert neighbour_heights((0.0, 0.0), 100.0, [], default) is None


def test_the_default_reads_the_footprint_a_shed_and_an_annex_are_one_storey():
    shed = footprint_default(1.5, 12.0)
    assert shed.source == "default" and shed.eave == 3.0 and "12 m²" in shed.reason
    annex = footprint_default(2.5, 40.0, attached_area=200.0)
    assert annex.eave == 3.0 and "annex" in annex.reason
    assert footprint_default(5.0, 150.0) is None and footprint_default(5.0, 150.0, attached_area=200.0) is None
    house = building_heights(5.0, fallback=footprint_default(5.0, 150.0))
    assert (house.eave, house.source, house.reason) == (6.0, "default", None)
    decided = building_heights(1.5, fallback=shed)
    assert (decided.eave, decided.source, decided.reason) == (3.0, "default", shed.reason)
    # attributes still decide before it
    assert building_heights(1.5, attributes={"height": "7"}, fallback=shed).source == "attributes"


def test_a_date_with_the_azimuth_gives_the_time_and_the_elevation():
    when = datetime(2021, 6, 14, 9, 40, tzinfo=timezone.utc)
    azimuth, elevation = solar_position(when, 46.3, 5.2)
    found, at = date_sun(when.date(), azimuth, 46.3, 5.2)
    assert found == pytest.approx(elevation, abs=0.05) and abs((at - when).total_seconds()) < 60
    with pytest.raises(EngineError, match="never stands at azimuth 10.0"):
        date_sun(when.date(), 10.0, 46.3, 5.2)  # in June at 46° N the sun rises at about 55°: never at 10°


def test_a_drawn_block_with_its_date_gets_the_elevation_from_the_shadows_azimuth(tmp_path):
    when = datetime(2021, 4, 20, 9, 0, tzinfo=timezone.utc)
    sun = solar_position(when, 46.478, 5.217)  # the drawn block's place (EPSG:2154 870000, 6600000)
    image, footprints, truth = draw_block(tmp_path, sun=sun)
    heights, cues = block_heights(image, footprints, BatchSettings(sun_date="2021-04-20", height_correction="none"),
                                  {})
    facts = cues.sun_facts
    assert facts["azimuth_from"] == "image" and facts["elevation_from"] == "date"
    assert angle_apart(cues.sun.azimuth_deg, sun[0]) < 3.0 and abs(cues.sun.elevation_deg - sun[1]) < 3.0
    assert abs((datetime.fromisoformat(facts["time"]) - when).total_seconds()) < 20 * 60
    assert sum(item.source == "image" for item in heights.values()) >= 8


def test_sun_date_and_sun_time_together_are_refused_naming_both():
    with pytest.raises(SettingError, match="--sun-time"):
        BatchSettings(sun_date="2021-06-14", sun_time="2021-06-14T10:00:00Z")
    with pytest.raises(SettingError, match="not an ISO date"):
        BatchSettings(sun_date="14/06/2021")


@pytest.mark.parametrize("text, says", [
    ("[1, 2]", "not an object"), ("{", "not readable JSON"), ('{"a": {"ridge_height": 5}}', "unknown keys"),
    ('{"a": {"eave_height": -2}}', "positive number"), ('{"a": {"eave_height": 6, "top_height": 4}}', "below"),
    ('{"a": 7}', "give {")])
def test_a_bad_known_heights_file_is_one_line_naming_the_file_and_the_fix(tmp_path, text, says):
    path = tmp_path / "known.json"
    path.write_text(text)
    with pytest.raises(EngineError, match=says) as error:
        read_known_heights(path)
    assert str(path) in str(error.value) and "\n" not in str(error.value)
    path.write_text('{"a": {"top_height": 9.5}, "b": {"eave_height": 3, "top_height": 5}, "c": {}}')
    assert read_known_heights(path) == {"a": (None, 9.5), "b": (3.0, 5.0)}


@pytest.mark.slow
def test_batch_takes_known_heights_and_says_the_sun_came_from_them(tmp_path):
    image, footprints, truth = draw_block(tmp_path / "block")
    known = {name: {"eave_height": metres, "top_height": metres} for name, metres in list(truth.items())[::2]}
    path = tmp_path / "known.json"
    path.write_text(json.dumps({**known, "nowhere": {"top_height": 8.0}}))
    out = tmp_path / "out"
    done = run_engine_cli("batch", "--image", image, "--footprints", footprints, "--out", out, "--points", 200,
                          "--workers", 1, "--known-heights", path, "--height-correction", "none", "--quiet")
    assert done.returncode == 0, done.stderr
    assert "1 buildings not among the footprints" in done.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["sun"]["elevation_from"] == "5 known buildings"
    sources = {entry["id"]: entry["height_source"] for entry in manifest["buildings"]}
    assert all(sources[name] == ("user" if name in known else "image") for name in truth)
    record = json.loads((out / "buildings" / "B00.json").read_text())
    assert record["settings"]["known_heights_identity"]["size"] == path.stat().st_size
    bad = tmp_path / "bad.json"
    bad.write_text('{"B00": {"eave_height": "tall"}}')
    refused = run_engine_cli("batch", "--image", image, "--footprints", footprints, "--out", tmp_path / "other",
                             "--known-heights", bad, "--quiet")
    assert refused.returncode != 0 and len(refused.stderr.strip().splitlines()) == 1
    assert "B00" in refused.stderr and not (tmp_path / "other").exists()
