"""``reconstruct`` with a surface model (--ndsm, --dsm + --dtm, --lidar): the building's mask is its footprint
in the georeferenced image's CRS, its heights and roof come from the model, its CityJSON carries the ground's
altitude; an image without a georeference is refused in one line."""
import json
from pathlib import Path

import numpy as np
import pytest

from helpers import REPO
from engine.cli import main
from engine.geo.footprints import clean_polygon, rasterise, read_footprints
from engine.geo.orthophoto import read_orthophoto
from test_surface_roof import HIGH, LOW, halves, stepped_roofs
from test_surface_heights import CELL, write_raster
from make_block import CRS, make_block  # noqa: E402 - test_surface_heights put examples/ on the path

BRESSE = REPO.parent / "shared/realworld/ign_bresse"


def footprint_mask(image, footprints, index: int, out: Path) -> tuple:
    """(the footprint ``index``'s mask on the image's grid written as a PNG, its polygon)."""
    import cv2

    photo = read_orthophoto(image)
    polygon = clean_polygon(read_footprints(footprints, photo.crs)[index].geometry)[0]
    mask = rasterise(polygon, photo.to_pixels, (0, 0), photo.rgb.shape[:2])
    cv2.imwrite(str(out), mask.astype(np.uint8) * 255)
    return out, polygon


def city_vertices(path) -> tuple:
    city = json.loads(Path(path).read_text())
    (building,) = city["CityObjects"].values()
    return np.asarray(city["vertices"]) * city["transform"]["scale"] + city["transform"]["translate"], \
        building["attributes"]


@pytest.mark.skipif(not BRESSE.is_dir(), reason="needs ../shared/realworld/ign_bresse")
def test_a_real_orthophoto_with_its_dsm_and_dtm_gives_the_lidar_heights_and_altitudes(tmp_path, capsys):
    truth = {b["name"]: b for b in json.loads((BRESSE / "buildings.json").read_text())["buildings"]}
    mask, _ = footprint_mask(BRESSE / "image.tif", BRESSE / "footprints.geojson", 1, tmp_path / "b01.png")
    common = ["reconstruct", str(BRESSE / "image.tif"), "--mask", str(mask), "--points", "500",
              "--dsm", str(BRESSE / "dsm_0.5m.tif"), "--dtm", str(BRESSE / "dtm_0.5m.tif")]
    assert main([*common, "--out", str(tmp_path / "b01.ply"), "--cityjson-out", str(tmp_path / "b01.city.json")]) == 0
    printed = capsys.readouterr().out
    assert "from surface" in printed and "the roof as the surface model measured it" in printed
    vertices, attributes = city_vertices(tmp_path / "b01.city.json")
    assert attributes["aim2pc_height_source"] == "surface" and attributes["aim2pc_roof_source"] == "surface"
    known = truth["b01"]
    assert abs(attributes["aim2pc_top_height"] - known["roof_height_p95_m"]) < 0.4
    assert abs(attributes["aim2pc_base_altitude"] - known["ground_elev_m"]) < 0.3
    assert abs(vertices[:, 2].min() - attributes["aim2pc_base_altitude"]) < 0.01  # z: altitudes
    assert abs(vertices[:, 2].max() - attributes["aim2pc_base_altitude"] - known["roof_height_p95_m"]) < 0.5
    assert main([*common, "--heights-above-ground", "--out", str(tmp_path / "above.ply"), "--cityjson-out",
                 str(tmp_path / "above.city.json")]) == 0
    assert abs(city_vertices(tmp_path / "above.city.json")[0][:, 2].min()) < 0.01


def test_a_generated_geotiff_and_ndsm_shape_the_solid_with_the_measured_step(tmp_path):
    from engine.heights.surface import open_surface_model
    from engine.lod2.solid import solid_from_reconstruction
    from engine.pipeline import reconstruct

    drawn = make_block(tmp_path, count=1)
    photo = read_orthophoto(drawn["tif"])
    shape = (int(round(photo.rgb.shape[0] * photo.gsd / CELL)), int(round(photo.rgb.shape[1] * photo.gsd / CELL)))
    ndsm = write_raster(tmp_path / "ndsm.tif", np.nan_to_num(stepped_roofs(drawn["houses"], shape), nan=-9999.0))
    mask, _ = footprint_mask(drawn["tif"], drawn["geojson"], 0, tmp_path / "mask.png")
    model = open_surface_model({"ndsm": ndsm}, CRS, photo.bounds)
    try:
        result = reconstruct(drawn["tif"], mask=str(mask), gsd=photo.gsd, points=500, surface=model, photo=photo)
    finally:
        model.close()
    assert result.settings["height_source"] == "surface" and result.settings["roof_source"] == "surface"
    assert abs(result.settings["top_height"] - HIGH) < 0.2 and result.points[:, 2].max() <= HIGH + 0.01
    solid = solid_from_reconstruction(result)
    # the image's frame (x = column, y = -row, metres) -> the CRS, where the drawn halves are
    a, _, c, _, e, f = photo.transform
    points = np.array(halves(np.asarray(drawn["houses"][0]["outline"])))
    frame = np.column_stack([(points[:, 0] - c) / a * photo.gsd, (points[:, 1] - f) / -e * photo.gsd])
    assert np.allclose(solid.roof_heights_at(frame), [LOW, HIGH], atol=0.3)


def test_an_image_without_a_georeference_given_a_surface_model_is_refused_in_one_line(tmp_path, capsys):
    import cv2

    image = tmp_path / "roof.png"
    cv2.imwrite(str(image), np.full((64, 64, 3), 128, np.uint8))
    ndsm = write_raster(tmp_path / "ndsm.tif", np.zeros((8, 8), np.float32))
    out = tmp_path / "roof.ply"
    assert main(["reconstruct", str(image), "--ndsm", str(ndsm), "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and "is not georeferenced" in error and "world file" in error
    assert not out.exists()
