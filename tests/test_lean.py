"""Heights from the lean of an off-nadir orthophoto: the lean reader, the view solved from a block of
buildings, the view from the image's metadata, the cues combined, and batch recording which cues decided.

The fixture ``tests/data/lean_block`` holds ten buildings the Blender generator rendered through one camera
15 degrees off nadir from azimuth 230 and rectified onto the ground, under one sun (azimuth 137, elevation
35 degrees; ``tests/data/lean_block/make.sh``), with their footprints and true heights."""
import json
import math

import cv2
import numpy as np
import pytest

from helpers import REPO, run_engine_cli
from bench.results.heights import compose_block
from engine.errors import EngineError
from engine.heights.lean import (LeanReading, View, combine_cues, lean_eave, metadata_view, read_lean, solve_off_nadir,
                             solve_view_azimuth)
from engine.heights.rule import ImageReading

FIXTURE = REPO / "tests" / "data" / "lean_block"
TRUTH = json.loads((FIXTURE / "truth.json").read_text())
VIEW = View(230.0, 15.0)


def building(name, fixture=FIXTURE, outline="footprint"):
    rgb = cv2.cvtColor(cv2.imread(str(fixture / f"{name}.jpg")), cv2.COLOR_BGR2RGB)
    return rgb, cv2.imread(str(fixture / f"{name}_{outline}.png"), cv2.IMREAD_GRAYSCALE) > 127


def test_a_generated_building_with_a_known_view_gets_its_eave_within_10_percent_from_its_lean():
    name = "syn49_000009"  # a gable roof: eave 7.21 m at 0.33 m per pixel, leaning 1.9 m off its footprint
    rgb, footprint = building(name)
    truth = TRUTH[name]
    reading = read_lean(rgb, footprint, truth["gsd_m"], VIEW)
    assert reading.reason is None
    lean = np.array(reading.offset_m)
    assert np.dot(lean, VIEW.lean_direction()) == pytest.approx(np.linalg.norm(lean))  # away from the camera
    eave, sigma, reason = lean_eave(reading, VIEW)
    assert reason is None and eave == pytest.approx(truth["eave_m"], rel=0.10) and 0 < sigma < 2.0
    assert lean_eave(reading, View(230.0))[2] == "the view's off-nadir angle is unknown: give --view-off-nadir"


def test_the_view_azimuth_solved_from_a_generated_block_of_ten_buildings_is_within_5_degrees():
    crops, masks = zip(*(building(name) for name in TRUTH))
    fit = solve_view_azimuth(crops, masks, [TRUTH[name]["gsd_m"] for name in TRUTH])
    assert fit.buildings == 10 and fit.reason is None
    assert abs((fit.azimuth_deg - 230.0 + 180.0) % 360.0 - 180.0) < 5.0


def test_a_nadir_block_shows_no_lean_and_says_so():
    nadir = REPO / "tests" / "data" / "shadow_block"
    truth = json.loads((nadir / "truth.json").read_text())
    crops, masks = zip(*(building(name, nadir, "mask") for name in truth))
    fit = solve_view_azimuth(crops, masks, [truth[name]["gsd_m"] for name in truth])
    assert fit.azimuth_deg is None and "nadir" in fit.reason


def test_the_view_angle_is_scaled_by_the_shadows_only_where_leans_grow_with_height():
    leaning = [LeanReading((0.0, math.tan(math.radians(15.0)) * eave), 5.0, 0.1) for eave in (3.0, 6.0, 9.0, 12.0)]
    angle, why = solve_off_nadir(leaning, [3.0, 6.0, 9.0, 12.0])
    assert why is None and angle == pytest.approx(15.0)
    offset = [LeanReading((0.0, 1.5 + 0.1 * k), 5.0, 0.1) for k in range(4)]  # footprints 1.5 m off their roofs
    angle, why = solve_off_nadir(offset, [12.0, 3.0, 9.0, 6.0])
    assert angle is None and "do not grow with the buildings' heights" in why
    assert solve_off_nadir(offset, [None] * 4)[0] is None


def test_the_view_is_read_from_a_satellite_images_metadata():
    view = metadata_view({"IMD:IMAGE_1.MEANSATAZ": "230.5", "IMD:IMAGE_1.MEANSATEL": "75.0;",
                          "IMD:IMAGE_1.MEANOFFNADIRVIEWANGLE": "13.2"})
    assert view == {"azimuth_deg": 230.5, "off_nadir_deg": 15.0}
    assert metadata_view({"MEANOFFNADIRVIEWANGLE": "13.2"})["off_nadir_deg"] == 13.2  # no elevation told
    assert metadata_view({"MEANSATAZ": "north"}) == {"azimuth_deg": None, "off_nadir_deg": None}


def test_the_cues_combine_by_their_uncertainty_and_say_which_were_read():
    shadow = ImageReading(6.0, 9.0, 0.5, 1.0, rays=30, top_cue="shadow", cues="shadow")
    both = combine_cues(shadow, (8.0, 1.0, None), half_span=5.0)
    assert both.cues == "shadow+lean" and both.eave == pytest.approx(6.4)  # weights 4 : 1
    assert both.top == pytest.approx(9.4) and both.eave_sigma < 0.5
    lean_only = combine_cues(ImageReading(None, None, reason="no dark band"), (8.0, 1.0, None), half_span=5.0)
    assert (lean_only.cues, lean_only.eave, lean_only.reason) == ("lean", 8.0, None) and lean_only.top > 8.0
    neither = combine_cues(ImageReading(None, None, reason="no dark band"), (None, None, "the view is nadir"), 5.0)
    assert neither.eave is None and neither.reason == "shadow: no dark band; lean: the view is nadir"


def test_bad_lean_inputs_are_one_clear_error():
    rgb, footprint = building("syn49_000009")
    with pytest.raises(EngineError, match="crop's size"):
        read_lean(rgb, footprint[1:], 0.33, VIEW)
    with pytest.raises(EngineError, match="ground sampling distance"):
        read_lean(rgb, footprint, 0.0, VIEW)


def test_batch_solves_one_view_for_the_block_and_records_the_cues_per_building(tmp_path):
    image, footprints = compose_block(FIXTURE, tmp_path, outline="footprint")
    done = run_engine_cli("batch", "--image", image, "--footprints", footprints, "--out", tmp_path / "out",
                          "--points", 200, "--workers", 1, "--sun-azimuth", 137, "--sun-elevation", 35,
                          "--height-correction", "learned", "--quiet")
    assert done.returncode == 0, done.stderr
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    view = manifest["view"]
    assert (view["azimuth_from"], view["off_nadir_from"]) == ("image", "image")
    assert abs((view["azimuth_deg"] - 230.0 + 180.0) % 360.0 - 180.0) < 5.0
    assert 5.0 < view["off_nadir_deg"] < 25.0  # scaled by the shadows' eaves
    cues = {entry["height_cues"] for entry in manifest["buildings"]}  # corrected where inside its training range
    assert "shadow+shading+correction+lean" in cues and cues <= {"shadow+shading+correction+lean", "shadow+lean"}

    given = run_engine_cli("batch", "--image", image, "--footprints", footprints, "--out", tmp_path / "given",
                           "--points", 200, "--workers", 1, "--sun-azimuth", 137, "--sun-elevation", 35,
                           "--view-azimuth", 230, "--view-off-nadir", 15, "--limit", 2, "--height-correction", "none")
    assert given.returncode == 0, given.stderr
    assert "view azimuth 230.0 deg (from user), off nadir 15.0 deg (from user)" in given.stdout
    entries = json.loads((tmp_path / "given" / "manifest.json").read_text())["buildings"]
    assert {entry["height_cues"] for entry in entries} == {"shadow+lean"}  # as read
    refused = run_engine_cli("batch", "--image", image, "--footprints", footprints, "--out", tmp_path / "bad",
                             "--sun-elevation", 35, "--view-off-nadir", 75)
    assert refused.returncode == 2 and "--view-off-nadir" in refused.stderr and not (tmp_path / "bad").exists()
