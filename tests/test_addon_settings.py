"""The add-on's bpy-light helpers on real components: the georeference (with pyproj), the sampler steps of
the shipped checkpoint (read by the real engine), and how an engine error names its panel field."""
from __future__ import annotations

import pytest

from aim2pc_addon.common.errors import FIELD_LABELS, error_text
from aim2pc_addon.common.georef import KEYS, read_georeference, same_crs, write_georeference
from aim2pc_addon.reconstruct.steps import checkpoint_steps, step_label, steps_problem
from engine.errors import EngineError


def test_the_georeference_is_written_all_or_none():
    scene = {}
    write_georeference(scene, "epsg:32616", (500000.5, 4649776.0))
    assert scene == {"SRID": "EPSG:32616", "crs x": 500000.5, "crs y": 4649776.0}  # the code BlenderGIS parses
    assert read_georeference(scene).crs == "EPSG:32616" and read_georeference(scene).origin == (500000.5, 4649776.0)
    for crs, origin in ((None, (1.0, 2.0)), ("EPSG:32616", None)):
        untouched = {}
        with pytest.raises(ValueError):
            write_georeference(untouched, crs, origin)
        assert untouched == {}
    with pytest.raises(Exception):  # pyproj cannot read it: nothing is written
        write_georeference(untouched, "no such CRS", (1.0, 2.0))
    assert not any(key in untouched for key in KEYS)


def test_a_crs_without_an_origin_reads_as_such():
    assert read_georeference({"SRID": "EPSG:25832"}) == read_georeference({"SRID": "EPSG:25832", "crs x": 1.0})
    assert read_georeference({"SRID": "EPSG:25832"}).origin is None
    assert read_georeference({}).crs is None


def test_crss_compare_through_pyproj_not_as_strings():
    import pyproj

    wkt = pyproj.CRS.from_epsg(32633).to_wkt()
    assert same_crs("EPSG:32633", "epsg:32633")
    assert same_crs("EPSG:32633", wkt)
    assert same_crs("EPSG:32633", "+proj=utm +zone=33 +datum=WGS84 +units=m +no_defs")
    assert not same_crs("EPSG:32633", "EPSG:25832")
    assert not same_crs("EPSG:32633", "EPSG:32616")


def test_the_shipped_checkpoint_offers_the_start_and_one_refinement_step():
    available = checkpoint_steps(None)
    assert list(available.supported) == [0, 1]
    assert available.own == 1 and available.menu
    assert [step_label(steps) for steps in available.supported] == ["Start only (0)", "Refine (1)"]
    assert steps_problem(None, available) == steps_problem(0, available) == steps_problem(1, available) == ""
    assert steps_problem(20, available) == ("Sampler Steps 20 is not supported by this checkpoint: it takes 0 or 1 "
                                            "steps")


def test_an_engine_error_about_a_setting_names_the_panel_field():
    class SettingError(EngineError):  # the shape engine.errors.SettingError has: the setting's name
        def __init__(self, message, setting):
            super().__init__(message)
            self.setting = setting

    assert error_text(SettingError("points must be at least 16", "points")) == \
        f"points must be at least 16 (set {FIELD_LABELS['points']} in the panel)"
    assert error_text(SettingError("gsd must be positive", "gsd")) == "gsd must be positive (set Metres per Pixel in the panel)"
    assert error_text(EngineError("the mask is empty")) == "the mask is empty"
    assert error_text(KeyError("x")).startswith("KeyError: ")


def test_the_engines_surface_model_and_sun_errors_read_in_the_panels_words():
    from engine.heights.surface import surface_files
    from engine.settings import BatchSettings

    with pytest.raises(EngineError) as missing:
        surface_files(ndsm="/no/such/ndsm.tif")
    assert error_text(missing.value).startswith("the Surface Model /no/such/ndsm.tif: no such file")
    with pytest.raises(EngineError) as alone:
        BatchSettings(dsm="dsm.tif")
    assert error_text(alone.value) == ("Terrain is needed with the Surface Model: give both the Surface Model and "
                                       "the Terrain (or an nDSM with the Surface Model)")
    with pytest.raises(EngineError) as late:
        BatchSettings(sun_time="2021-06-14T25:00")
    assert error_text(late.value).startswith("Sun Time '2021-06-14T25:00' is not an ISO date and time")


def test_the_height_correction_is_the_engines_and_as_read_by_default():
    """Reconstruct's and City Block's Height Correction: the engine's choices, "none" (As read) by default, passed
    on as the engine's ``height_correction``; a block request stored before the field loads (the learned
    correction its block was built with)."""
    import json
    from dataclasses import asdict, fields
    from types import SimpleNamespace

    import aim2pc_addon.block.operators as block
    import aim2pc_addon.reconstruct.operators as reconstruct
    import aim2pc_addon.reconstruct.properties as properties
    from engine.settings import HEIGHT_CORRECTIONS, BatchSettings, ReconstructSettings

    for group, module in ((properties.AIM2PCSettings, properties), (block.BlockInputs, block)):
        prop = eval(group.__annotations__["height_correction"], vars(module))  # as Blender reads the annotation
        assert prop.keywords["default"] == "none" and prop.keywords["name"] == "Height Correction"
        assert sorted(item[0] for item in prop.keywords["items"]) == sorted(HEIGHT_CORRECTIONS)
    panel = SimpleNamespace(use_gsd=True, eave_height=0.0, ridge_height=0.0, storeys=0, sun_elevation=40.0,
                            sun_azimuth=-1.0, height_correction="learned")
    passed = reconstruct.metric_heights(panel)
    assert passed["height_correction"] == "learned"
    assert ReconstructSettings(gsd=0.1, **passed).height_correction == "learned"
    assert {field.name for field in fields(reconstruct.Request)} >= {"height_correction"}
    assert "height_correction" in {field.name for field in fields(BatchSettings)}
    request = block.BlockRequest("Scene", "o.tif", "f.geojson", "out", None, "height", "building:levels", None,
                                 100, None, "AUTO", None, height_correction="none")
    assert block.BlockRequest(**json.loads(json.dumps(asdict(request)))) == request
    stored = {key: value for key, value in asdict(request).items() if key != "height_correction"}
    assert block.BlockRequest(**json.loads(json.dumps(stored))).height_correction == "learned"
