"""The sun from a surface model's cast shadows (engine.heights.surface_sun, #38 item 4): on a drawn block whose
shadows are drawn from a known sun and whose DSM covers its west part only, the sun is solved within a few
degrees, and batch reads the buildings the model does not cover from the image under it; a photo without
shadows is refused with the reason."""
import json

import cv2
import numpy as np
import pytest

from helpers import run_engine_cli
from engine.geo.orthophoto import read_orthophoto, write_geotiff
from engine.heights.shadows import shadow_direction
from engine.heights.surface_sun import MIN_SCORE, given_surface_sun
from engine.settings import BatchSettings

CRS = "EPSG:32633"
ORIGIN = (500000.0, 5540000.0)
GSD = 0.25
SIZE_M = 64.0
SUN = (140.0, 42.0)
GROUND = 100.0
COVERED_WEST_OF_M = 40.0  # the DSM holds the block west of this (metres from the west edge)
# (west, north, width, depth, height) metres from the top-left corner: flat roofs
HOUSES = [(4, 6, 10, 8, 6.0), (22, 4, 9, 12, 9.0), (5, 30, 12, 9, 4.5), (24, 34, 8, 10, 7.5), (6, 50, 9, 8, 5.0),
          (46, 8, 10, 9, 6.5), (46, 34, 9, 10, 8.0)]


def drawn_block(folder, sun=SUN, shadows=True) -> dict:
    """The orthophoto (lawn, each house's shadow drawn as its roof outline swept along the sun's shadow by its
    height over the tangent of the elevation, then the roofs), its DSM (west part) and DTM, the footprints."""
    from pyproj import Transformer

    pixels = int(SIZE_M / GSD)
    rng = np.random.default_rng(3)
    image = np.array([150.0, 165.0, 120.0]) + rng.normal(0.0, 6.0, (pixels, pixels, 1))
    dsm = np.full((pixels, pixels), GROUND, np.float32)
    step = shadow_direction(sun[0]) / np.tan(np.radians(sun[1])) / GSD  # image pixels per metre of height
    for west, north, width, depth, height in HOUSES:
        corners = np.array([[west, north], [west + width, north], [west + width, north + depth],
                            [west, north + depth]]) / GSD
        if shadows:
            hull = cv2.convexHull(np.vstack([corners, corners + step * height]).astype(np.float32))
            cv2.fillConvexPoly(image, np.round(hull).astype(np.int32), (55.0, 60.0, 50.0))
        rows, cols = slice(int(north / GSD), int((north + depth) / GSD)), slice(int(west / GSD), int((west + width) / GSD))
        image[rows, cols] = (170.0, 95.0, 80.0)
        dsm[rows, cols] = GROUND + height
    transform = (GSD, 0.0, ORIGIN[0], 0.0, -GSD, ORIGIN[1])
    write_geotiff(folder / "photo.tif", np.clip(image, 0, 255).astype(np.uint8), transform, CRS)
    uncovered = np.zeros_like(dsm, bool)
    uncovered[:, int(COVERED_WEST_OF_M / GSD):] = True
    for name, values in (("dsm", np.where(uncovered, -9999.0, dsm)), ("dtm", np.where(uncovered, -9999.0, GROUND))):
        write_geotiff(folder / f"{name}.tif", values.astype(np.float32)[None], transform, CRS)
        import rasterio

        with rasterio.open(folder / f"{name}.tif", "r+") as raster:
            raster.nodata = -9999.0
    to_wgs84 = Transformer.from_crs(CRS, "EPSG:4326", always_xy=True)
    features = []
    for number, (west, north, width, depth, _) in enumerate(HOUSES):
        x = ORIGIN[0] + np.array([west, west + width, west + width, west, west])
        y = ORIGIN[1] - np.array([north, north, north + depth, north + depth, north])
        lon, lat = to_wgs84.transform(x, y)
        features.append({"type": "Feature", "properties": {"name": f"h{number}"},
                         "geometry": {"type": "Polygon", "coordinates": [[[a, b] for a, b in zip(lon, lat)]]}})
    (folder / "footprints.geojson").write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return {"photo": folder / "photo.tif", "dsm": folder / "dsm.tif", "dtm": folder / "dtm.tif",
            "footprints": folder / "footprints.geojson"}


def unknown_sun() -> dict:
    return {"azimuth_deg": None, "azimuth_from": None, "elevation_deg": None, "elevation_from": None}


def test_a_dsm_covering_part_of_the_orthophoto_solves_its_sun_within_a_few_degrees(tmp_path):
    files = drawn_block(tmp_path)
    settings = BatchSettings(dsm=str(files["dsm"]), dtm=str(files["dtm"]))
    found = given_surface_sun(unknown_sun(), read_orthophoto(files["photo"]), settings)
    assert (found["azimuth_from"], found["elevation_from"]) == ("surface model", "surface model")
    assert abs((found["azimuth_deg"] - SUN[0] + 180.0) % 360.0 - 180.0) <= 3.0
    assert abs(found["elevation_deg"] - SUN[1]) <= 3.0
    assert found["surface_sun_score"] >= MIN_SCORE and "surface_sun_why" not in found


def test_no_sun_is_solved_where_the_model_gives_every_building_its_heights(tmp_path):
    """The sun would serve the image's reading only; where the model decides every footprint it is not solved
    (it cost a third of batch's time on 100 buildings), and the sun's record says why."""
    from shapely.geometry import box

    files = drawn_block(tmp_path)
    photo = read_orthophoto(files["photo"])
    settings = BatchSettings(dsm=str(files["dsm"]), dtm=str(files["dtm"]))
    covered = [box(ORIGIN[0] + west, ORIGIN[1] - north - depth, ORIGIN[0] + west + width, ORIGIN[1] - north)
               for west, north, width, depth, _ in HOUSES if west + width < COVERED_WEST_OF_M]
    found = given_surface_sun(unknown_sun(), photo, settings, covered)
    assert found["azimuth_deg"] is None and found["elevation_deg"] is None
    assert found["surface_sun_why"].startswith("the surface model gives every building its heights")
    # one footprint beyond the model: the sun is solved for it
    east = [box(ORIGIN[0] + 46, ORIGIN[1] - 17, ORIGIN[0] + 56, ORIGIN[1] - 8)]
    assert given_surface_sun(unknown_sun(), photo, settings, covered + east)["azimuth_from"] == "surface model"


def test_a_photo_without_the_models_shadows_is_refused_with_the_reason(tmp_path):
    files = drawn_block(tmp_path, shadows=False)
    settings = BatchSettings(dsm=str(files["dsm"]), dtm=str(files["dtm"]))
    found = given_surface_sun(unknown_sun(), read_orthophoto(files["photo"]), settings)
    assert found["azimuth_deg"] is None and found["elevation_deg"] is None
    assert "match the photo's dark pixels too weakly" in found["surface_sun_why"]


@pytest.mark.slow
def test_batch_reads_the_buildings_the_model_does_not_cover_under_the_sun_it_solves(tmp_path):
    files = drawn_block(tmp_path)
    out = tmp_path / "out"
    done = run_engine_cli("batch", "--image", files["photo"], "--footprints", files["footprints"], "--out", out,
                          "--dsm", files["dsm"], "--dtm", files["dtm"], "--points", 200, "--workers", 1, "--quiet")
    assert done.returncode == 0, done.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    sun = manifest["sun"]
    assert (sun["azimuth_from"], sun["elevation_from"]) == ("surface model", "surface model")
    assert sun["surface_sun_score"] >= MIN_SCORE
    for entry in manifest["buildings"]:
        west, _, _, _, height = HOUSES[int(entry["id"][1:])]
        if west < COVERED_WEST_OF_M:
            assert entry["height_source"] == "surface"
        else:  # outside the model: its shadow under the solved sun
            assert entry["height_source"] == "image", entry["height_reason"]
            assert entry["eave_height"] == pytest.approx(height, rel=0.15)
