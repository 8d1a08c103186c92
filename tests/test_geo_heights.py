"""Metric heights: the one rule (user, attributes, default) and the cloud mapped onto it."""
import cv2
import numpy as np
import pytest

from helpers import EXAMPLE_IMAGE, EXAMPLE_MASK, run_engine_cli
from engine.errors import EngineError
from engine.heights.rule import (DEFAULT_STOREYS, MAX_ROOF_RISE, STOREY_HEIGHT, Heights, building_heights,
                                edited_heights, metric_points, metric_z, model_z, rescaled_z, roof_metres)
from engine.core.files import read_ply
from engine.pipeline import reconstruct
from engine.core.frame import EAVE_HEIGHT, RIDGE_HEIGHT
from engine.roof.prior import sample_extrusion


def test_user_values_win_over_attributes_which_win_over_the_default():
    attributes = {"height": "12.5 m", "roof:height": 3.5, "building:levels": 9}
    assert building_heights(4.0, eave=5.0, ridge=9.0, attributes=attributes) == Heights(5.0, 9.0, 0.0, "user")
    assert building_heights(4.0, attributes=attributes) == Heights(9.0, 12.5, 0.0, "attributes")
    levels = building_heights(4.0, attributes={"building:levels": "4"})
    assert levels.eave == pytest.approx(4 * STOREY_HEIGHT) and levels.source == "attributes"
    default = building_heights(4.0, attributes={"height": "tall"})  # unreadable: ignored
    assert default.source == "default" and default.eave == pytest.approx(DEFAULT_STOREYS * STOREY_HEIGHT)
    assert default.ridge - default.eave == pytest.approx(4.0 * np.tan(np.radians(30.0)))
    assert building_heights(40.0).ridge - building_heights(40.0).eave == pytest.approx(MAX_ROOF_RISE)
    assert building_heights(4.0, storeys=3).eave == pytest.approx(3 * STOREY_HEIGHT)
    renamed = building_heights(4.0, attributes={"H": 20, "min_height": 4}, fields={"height": "H"})
    assert (renamed.base, renamed.ridge) == (4.0, 20.0) and renamed.eave > renamed.base
    with pytest.raises(EngineError, match="ridge height"):
        building_heights(4.0, eave=8.0, ridge=6.0)
    with pytest.raises(EngineError, match="positive"):
        building_heights(4.0, storeys=-1)


def test_a_pixel_cloud_is_mapped_piecewise_onto_the_heights():
    mask = np.zeros((80, 120), bool)
    mask[10:70, 10:110] = True
    cloud = sample_extrusion(mask, 4000, "hip")  # walls 0..75, roof 75..145 px
    metric = metric_points(cloud, 0.25, Heights(eave=4.0, ridge=9.0, base=1.0))
    np.testing.assert_allclose(metric[:, :2], cloud[:, :2] * 0.25)
    wall = cloud[:, 2] <= EAVE_HEIGHT
    np.testing.assert_allclose(metric[wall, 2], 1.0 + cloud[wall, 2] / EAVE_HEIGHT * 3.0)
    assert metric[:, 2].max() == pytest.approx(9.0)
    assert cloud[:, 2].max() == pytest.approx(RIDGE_HEIGHT, rel=0.02)
    ground = cloud[:, 2] == 0
    assert np.all(metric[ground, 2] == 1.0)


@pytest.mark.slow
def test_asked_heights_are_met_and_the_ply_says_its_units(tmp_path, tiny_checkpoint):
    out = tmp_path / "house.ply"
    done = run_engine_cli("reconstruct", EXAMPLE_IMAGE, "--mask", EXAMPLE_MASK, "--checkpoint", tiny_checkpoint,
                          "--points", 2000, "--steps", 2, "--gsd", 0.05, "--eave-height", 4.5, "--ridge-height", 8,
                          "--out", out)
    assert done.returncode == 0, done.stderr
    points, _ = read_ply(out)
    assert points[:, 2].max() == pytest.approx(8.0, rel=0.02)
    header = out.read_bytes()[:600].decode("latin-1")
    assert "units: metres" in header and "eave 4.500 m, top 8.000 m (from user)" in header
    pixels = tmp_path / "pixels.ply"
    assert run_engine_cli("reconstruct", EXAMPLE_IMAGE, "--mask", EXAMPLE_MASK, "--checkpoint", tiny_checkpoint,
                          "--points", 500, "--steps", 1, "--out", pixels).returncode == 0
    assert "units: source pixels" in pixels.read_bytes()[:600].decode("latin-1")
    refused = run_engine_cli("reconstruct", EXAMPLE_IMAGE, "--mask", EXAMPLE_MASK, "--checkpoint", tiny_checkpoint,
                             "--eave-height", 4, "--out", tmp_path / "no.ply")
    errors = [line for line in refused.stderr.splitlines() if line.startswith("error:")]
    assert refused.returncode == 2 and len(errors) == 1 and "--gsd" in errors[0] and "Traceback" not in refused.stderr
    assert not (tmp_path / "no.ply").exists()


@pytest.mark.slow
@pytest.mark.bench
def test_zoom_check_the_same_house_at_three_zooms_is_the_same_metric_cloud(tmp_path):
    """The bundled L-house and the default model, at full, half and quarter resolution, each with its GSD."""
    image, mask = cv2.imread(str(EXAMPLE_IMAGE)), cv2.imread(str(EXAMPLE_MASK), 0)
    clouds = []
    for factor in (1, 2, 4):
        size = (image.shape[1] // factor, image.shape[0] // factor)
        cv2.imwrite(str(tmp_path / f"{factor}.png"), cv2.resize(image, size, interpolation=cv2.INTER_AREA))
        cv2.imwrite(str(tmp_path / f"{factor}_mask.png"), cv2.resize(mask, size, interpolation=cv2.INTER_AREA))
        clouds.append(reconstruct(tmp_path / f"{factor}.png", mask=tmp_path / f"{factor}_mask.png", points=4000,
                                  gsd=0.05 * factor).points)
    full = clouds[0]
    for other in clouds[1:]:
        np.testing.assert_allclose(np.ptp(other, axis=0), np.ptp(full, axis=0), rtol=0.05)
        for q in (90, 99, 100):
            assert np.percentile(other[:, 2], q) == pytest.approx(np.percentile(full[:, 2], q), rel=0.05)
    # A real-sized house (15 x 11 m at 0.05 m/px): a plausible height, not the 145 px ridge times the GSD.
    assert 3.0 < full[:, 2].max() < 20.0


@pytest.mark.slow
def test_reconstruct_takes_the_gsd_from_a_world_file(tmp_path, tiny_checkpoint):
    import shutil

    image = tmp_path / "house.jpg"
    shutil.copy(EXAMPLE_IMAGE, image)
    (tmp_path / "house.jgw").write_text("0.05\n0\n0\n-0.05\n500000.025\n5540000.0\n")
    out = tmp_path / "house.ply"
    done = run_engine_cli("reconstruct", image, "--mask", EXAMPLE_MASK, "--checkpoint", tiny_checkpoint,
                          "--points", 500, "--steps", 1, "--out", out)
    assert done.returncode == 0, done.stderr
    assert "ground sampling distance 0.05 m per pixel" in out.read_bytes()[:600].decode("latin-1")
    points, _ = read_ply(out)
    assert 3.0 < points[:, 2].max() < 20.0


def test_model_z_undoes_metric_z_and_a_roof_without_rise_stays_at_the_eaves():
    heights = Heights(eave=6.0, ridge=9.5, base=0.5)
    z = np.linspace(0.0, 150.0, 301)
    np.testing.assert_allclose(model_z(metric_z(z, heights, 150.0), heights, 150.0), z, atol=1e-9)
    flat = Heights(eave=6.0, ridge=6.0)
    assert (model_z(np.array([6.0, 6.8]), flat, RIDGE_HEIGHT) == EAVE_HEIGHT).all()


def plane_residual(x, y, z) -> float:
    design = np.column_stack([x, y, np.ones_like(x)])
    return float(np.abs(design @ np.linalg.lstsq(design, z, rcond=None)[0] - z).max())


def test_heights_set_by_hand_move_walls_and_roof_and_keep_a_roof_face_planar():
    old = Heights(6.0, 9.0, 1.0, "image", eave_sigma=0.4, top_sigma=0.5, reason=None)
    new = edited_heights(old, 4.0, 12.0)
    assert (new.base, new.eave, new.ridge, new.source, new.eave_sigma, new.top_sigma) == (1.0, 4.0, 12.0, "user",
                                                                                        None, None)
    assert rescaled_z(np.array([1.0, 3.5, 6.0, 7.5, 9.0]), old, new) == pytest.approx([1.0, 2.5, 4.0, 8.0, 12.0])
    # A roof face whose lower edge dips 0.2 m below the eave: moved as roof it stays a plane, moved by
    # height alone it would fold at the eave.
    x, y = (grid.ravel() for grid in np.meshgrid(np.linspace(0.0, 5.0, 6), np.linspace(0.0, 4.0, 5)))
    z = 5.8 + 0.64 * x
    moved = rescaled_z(z, old, new, on_roof=np.ones(z.size, dtype=bool))
    assert plane_residual(x, y, moved) < 1e-9 and moved.max() == pytest.approx(12.0)
    assert plane_residual(x, y, rescaled_z(z, old, new)) > 0.1
    assert edited_heights(Heights(6.0, 6.0), 4.0, 12.0).ridge == 4.0  # a flat roof stays flat
    with pytest.raises(EngineError, match="below the eave"):
        edited_heights(old, 5.0, 4.0)
    with pytest.raises(EngineError, match="above where the building starts"):
        edited_heights(old, 0.5, 4.0)


def test_the_roof_raster_never_rises_above_the_buildings_top():
    heights = Heights(eave=6.0, ridge=10.0)
    roof = np.array([[0.0, EAVE_HEIGHT, 120.0], [140.0, 0.0, 100.0]])  # model heights, 0 off the roof
    below_the_field = roof_metres(roof, heights, cloud_top=120.0)  # the cloud stops under the field's 140
    assert below_the_field.max() == pytest.approx(10.0) and below_the_field[0, 0] == 0.0
    assert below_the_field[0, 1] == pytest.approx(6.0)
    above_the_field = roof_metres(roof, heights, cloud_top=RIDGE_HEIGHT + 10.0)  # the cloud's own mapping
    assert above_the_field[1, 0] == pytest.approx(float(metric_z(140.0, heights, RIDGE_HEIGHT + 10.0)))
    assert above_the_field.max() < 10.0
