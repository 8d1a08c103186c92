"""Heights from a surface model (engine.heights.surface) on rasters and clouds drawn from the generator's own
houses with known heights: an nDSM, a DSM + DTM in another CRS, a LAZ with and without classes; a footprint
the model does not cover falls back with the reason; the ground's altitude reaches the record and the LAS."""
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import REPO
from engine.errors import EngineError
from engine.geo.footprints import clean_polygon, rasterise, read_footprints
from engine.heights.rule import building_heights
from engine.heights.surface import open_surface_model, surface_files
from engine.settings import BatchSettings, SettingError

sys.path.insert(0, str(REPO / "examples"))
from make_block import CRS, GSD, ORIGIN, make_block  # noqa: E402

CELL = 0.25  # metres: the drawn models' cells
GROUND = 200.0  # metres: the drawn terrain's altitude at the block's west edge
GROUND_SLOPE = 0.02  # rising eastward


def known_heights(number: int) -> tuple:
    """(eave, top) of the drawn house ``number``: flat roofs and pitched ones, 3 to 7.5 m eaves."""
    eave = 3.0 + (number % 4) * 1.5
    return eave, eave + (0.0 if number % 2 == 0 else 2.0)


def drawn_roofs(houses, shape) -> np.ndarray:
    """An nDSM (heights above the ground, CELL metres, north-up from ORIGIN) of each house's roof: flat at its
    eave, or a hip rising at 45 degrees from the eave at the outline to a flat top."""
    import cv2
    from shapely.geometry import Polygon

    ndsm = np.zeros(shape, np.float32)

    def to_pixels(xy):
        return np.column_stack([(xy[:, 0] - ORIGIN[0]) / CELL, (ORIGIN[1] - xy[:, 1]) / CELL])

    for number, house in enumerate(houses):
        eave, top = known_heights(number)
        inside = rasterise(Polygon(house["outline"]), to_pixels, (0, 0), shape)
        # from the outline: a boundary cell's centre lies half a cell inside it
        distance = (cv2.distanceTransform(np.pad(inside.astype(np.uint8), 1), cv2.DIST_L2, 5)[1:-1, 1:-1] - 0.5) * CELL
        ndsm[inside] = np.minimum(eave + distance, top)[inside]
    return ndsm


def ground_altitude(shape) -> np.ndarray:
    cols = np.arange(shape[1]) * CELL
    return (GROUND + GROUND_SLOPE * cols)[None, :].repeat(shape[0], axis=0).astype(np.float32)


def write_raster(path, values, crs=CRS, transform=None, nodata=-9999.0):
    import rasterio
    from rasterio.transform import Affine

    transform = transform or Affine(CELL, 0, ORIGIN[0], 0, -CELL, ORIGIN[1])
    with rasterio.open(path, "w", driver="GTiff", width=values.shape[1], height=values.shape[0], count=1,
                       dtype="float32", crs=crs, transform=transform, nodata=nodata) as out:
        out.write(values.astype(np.float32), 1)
    return path


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    folder = tmp_path_factory.mktemp("surface_block")
    drawn = make_block(folder, count=4)
    height, width = drawn["shape"]
    shape = (int(round(height * GSD / CELL)), int(round(width * GSD / CELL)))
    ndsm = drawn_roofs(drawn["houses"], shape)
    ground = ground_altitude(shape)
    polygons = [clean_polygon(f.geometry)[0] for f in read_footprints(drawn["geojson"], CRS)]
    return {**drawn, "folder": folder, "ndsm": ndsm, "ground": ground, "polygons": polygons,
            "ndsm_file": write_raster(folder / "ndsm.tif", ndsm),
            "dsm_file": write_raster(folder / "dsm.tif", ndsm + ground),
            "dtm_file": write_raster(folder / "dtm.tif", ground)}


def bounds(block):
    height, width = block["ndsm"].shape
    return ORIGIN[0], ORIGIN[1] - height * CELL, ORIGIN[0] + width * CELL, ORIGIN[1]


def readings(block, files):
    model = open_surface_model(surface_files(**files), CRS, bounds(block))
    try:
        return [model.read(polygon) for polygon in block["polygons"]], model
    finally:
        model.close()


def check_heights(found, top_within: float, flat_eave_within: float, pitched_eave_within: float) -> None:
    for number, reading in enumerate(found):
        eave, top = known_heights(number)
        heights = building_heights(4.0, attributes={"height": "30"}, surface=reading)  # the model wins over them
        assert heights.source == "surface", reading.reason
        assert abs(heights.ridge - top) <= top_within, (number, heights.ridge, top)
        assert abs(heights.eave - eave) <= (flat_eave_within if eave == top else pitched_eave_within), \
            (number, heights.eave, eave)
        assert heights.eave_sigma >= 0.1 and heights.top_sigma >= 0.1


def test_an_ndsm_drawn_from_the_generators_heights_gives_every_building_its_height(block):
    found, _ = readings(block, {"ndsm": block["ndsm_file"]})
    # The pitched roofs' eave band rises inward, so their eave reads a little high; their top is the plateau's.
    check_heights(found, top_within=0.2, flat_eave_within=0.2, pitched_eave_within=0.5)
    assert all(reading.base_altitude is None for reading in found)  # an nDSM has no ground altitude


def test_a_dsm_and_dtm_in_another_crs_are_reprojected_and_give_the_ground_altitude(block, tmp_path):
    from rasterio.transform import Affine
    from rasterio.warp import Resampling, calculate_default_transform, reproject

    height, width = block["ndsm"].shape
    source = Affine(CELL, 0, ORIGIN[0], 0, -CELL, ORIGIN[1])
    target, columns, rows = calculate_default_transform(CRS, "EPSG:3857", width, height, *bounds(block))
    warped = {}
    for name, values, resampling in (("dsm", block["ndsm"] + block["ground"], Resampling.nearest),
                                     ("dtm", block["ground"], Resampling.bilinear)):
        out = np.full((rows, columns), -9999.0, np.float32)
        reproject(values, out, src_transform=source, src_crs=CRS, dst_transform=target, dst_crs="EPSG:3857",
                  resampling=resampling, dst_nodata=-9999.0)
        warped[name] = write_raster(tmp_path / f"{name}_3857.tif", out, "EPSG:3857", target)
    found, _ = readings(block, warped)
    check_heights(found, top_within=0.3, flat_eave_within=0.3, pitched_eave_within=0.6)
    for reading, polygon in zip(found, block["polygons"]):
        expected = GROUND + GROUND_SLOPE * (polygon.centroid.x - ORIGIN[0])
        assert abs(reading.base_altitude - expected) < 0.2


def test_a_footprint_the_model_does_not_cover_falls_back_with_the_share_covered(block, tmp_path):
    ndsm = block["ndsm"].copy()
    west, _, east, _ = block["polygons"][1].bounds
    ndsm[:, int((west + (east - west) / 3 - ORIGIN[0]) / CELL):] = -9999.0  # house 1's west third is covered
    south = max(polygon.bounds[1] for polygon in block["polygons"][:2])
    ndsm[int((ORIGIN[1] - south) / CELL) + 1:] = -9999.0  # the second row (houses 2 and 3) is not
    found, _ = readings(block, {"ndsm": write_raster(tmp_path / "part.tif", ndsm)})
    assert found[0].reason is None  # the first house lies west of the cut
    assert 0.0 < found[1].coverage < 0.5 and "% of the footprint" in found[1].reason
    heights = building_heights(4.0, attributes={"building:levels": "2"}, surface=found[1])
    assert heights.source == "attributes" and heights.eave == 6.0
    assert heights.reason.startswith("surface model: the nDSM covers") and "at least 50% needed" in heights.reason
    outside = building_heights(4.0, surface=found[3])
    assert outside.source == "default" and "covers 0%" in outside.reason


def test_a_tree_over_a_roof_is_left_out_where_the_orthophoto_shows_it_green(block, tmp_path):
    from dataclasses import replace

    from engine.geo.orthophoto import read_orthophoto

    photo = read_orthophoto(block["tif"])
    polygon = block["polygons"][0]
    x0, _, _, y1 = polygon.bounds
    centre = (x0 + 1.0, y1 - 1.0)  # a 3 m crown over the house's north-west corner
    ndsm = block["ndsm"].copy()
    rows, cols = np.mgrid[0:ndsm.shape[0], 0:ndsm.shape[1]]
    crown = np.hypot(ORIGIN[0] + (cols + 0.5) * CELL - centre[0], ORIGIN[1] - (rows + 0.5) * CELL - centre[1]) < 3.0
    ndsm[crown] = 12.0
    rgb = photo.rgb.copy()
    rows, cols = np.mgrid[0:rgb.shape[0], 0:rgb.shape[1]]
    rgb[np.hypot(ORIGIN[0] + (cols + 0.5) * GSD - centre[0], ORIGIN[1] - (rows + 0.5) * GSD - centre[1]) < 3.0] = \
        (60, 120, 50)
    model = open_surface_model({"ndsm": write_raster(tmp_path / "tree.tif", ndsm)}, CRS, bounds(block))
    eave, top = known_heights(0)
    assert abs(model.read(polygon, replace(photo, rgb=rgb)).top - top) <= 0.2
    assert model.read(polygon).top > top + 3.0  # heights alone cannot tell the crown from the roof


def drawn_cloud(block, path, classified: bool, spacing: float = 0.35):
    """A LAZ of the drawn block: points jittered on a ``spacing`` grid at the ground's altitude plus the nDSM;
    classes ground 2 and building 6, or all 1 (never classified)."""
    import laspy

    rng = np.random.default_rng(0)
    left, bottom, right, top = bounds(block)
    x, y = np.meshgrid(np.arange(left, right, spacing), np.arange(bottom, top, spacing))
    x = x.ravel() + rng.uniform(0, spacing, x.size)
    y = y.ravel() + rng.uniform(0, spacing, y.size)
    rows = np.clip(((ORIGIN[1] - y) / CELL).astype(int), 0, block["ndsm"].shape[0] - 1)
    cols = np.clip(((x - ORIGIN[0]) / CELL).astype(int), 0, block["ndsm"].shape[1] - 1)
    above = block["ndsm"][rows, cols]
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.offsets, header.scales = np.array([left, bottom, 0.0]), np.array([0.001, 0.001, 0.001])
    header.add_crs(__import__("pyproj").CRS.from_user_input(CRS))
    cloud = laspy.LasData(header)
    cloud.x, cloud.y, cloud.z = x, y, block["ground"][rows, cols] + above
    cloud.classification = np.where(above > 0, 6, 2).astype(np.uint8) if classified else np.ones(x.size, np.uint8)
    cloud.write(str(path))
    return path


def test_a_classified_laz_gives_the_heights_and_the_ground_altitude(block, tmp_path):
    found, model = readings(block, {"lidar": drawn_cloud(block, tmp_path / "classified.laz", classified=True)})
    assert "ground class" in model.ground_from
    # a cloud's eave is its band's median: half the 1 m band up a 45 degree roof
    check_heights(found, top_within=0.2, flat_eave_within=0.2, pitched_eave_within=0.7)
    for reading, polygon in zip(found, block["polygons"]):
        assert abs(reading.base_altitude - (GROUND + GROUND_SLOPE * (polygon.centroid.x - ORIGIN[0]))) < 0.2


def test_a_laz_without_classes_is_ground_filtered_from_its_lowest_returns(block, tmp_path):
    found, model = readings(block, {"lidar": drawn_cloud(block, tmp_path / "unclassified.laz", classified=False)})
    assert "ground-filtered" in model.ground_from
    check_heights(found, top_within=0.3, flat_eave_within=0.3, pitched_eave_within=0.8)


def test_a_laz_over_another_place_is_refused_with_the_reason(block, tmp_path):
    cloud = drawn_cloud(block, tmp_path / "cloud.laz", classified=True)
    with pytest.raises(EngineError, match="0 points over the orthophoto"):
        open_surface_model({"lidar": cloud}, CRS, (0.0, 0.0, 10.0, 10.0))


def test_a_surface_model_is_one_of_ndsm_dsm_with_dtm_or_lidar():
    with pytest.raises(SettingError, match="both --dsm and --dtm"):
        BatchSettings(dsm="a.tif")
    with pytest.raises(SettingError, match="give one of them"):
        BatchSettings(ndsm="a.tif", lidar="b.laz")
    with pytest.raises(EngineError, match="--ndsm missing.tif: no such file"):
        surface_files(ndsm="missing.tif")


def test_the_ground_altitude_reaches_the_record_the_las_and_the_cityjson(block, tmp_path):
    import laspy

    from engine.batch import Settings, run_batch

    settings = Settings(points=200, dsm=str(block["dsm_file"]), dtm=str(block["dtm_file"]), cityjson=True)
    manifest = run_batch(block["tif"], block["geojson"], tmp_path / "out", settings=settings, workers=1)
    entries = {entry["id"]: entry for entry in manifest["buildings"]}
    assert manifest["done"] == 4 and {entry["height_source"] for entry in entries.values()} == {"surface"}
    las = laspy.read(str(tmp_path / "out/block.las"))
    record = json.loads((tmp_path / "out/buildings" / f"{manifest['buildings'][0]['id']}.json").read_text())
    assert record["settings"]["surface_identity"]["dsm"]["size"] == Path(block["dsm_file"]).stat().st_size
    for number, entry in enumerate(manifest["buildings"]):
        eave, top = known_heights(number)
        assert abs(entry["top_height"] - top) <= 0.2
        expected = GROUND + GROUND_SLOPE * (entry["centroid"][0] - ORIGIN[0])
        assert abs(entry["base_altitude"] - expected) < 0.2
        z = np.asarray(las.z)[np.asarray(las.building) == number]
        assert abs(z.max() - (entry["base_altitude"] + entry["top_height"])) < 0.05  # altitudes in the LAS
        city = json.loads((tmp_path / "out/buildings" / f"{entry['id']}.city.json").read_text())
        vertices = np.asarray(city["vertices"]) * city["transform"]["scale"] + city["transform"]["translate"]
        assert abs(vertices[:, 2].min() - entry["base_altitude"]) < 0.05  # the ground face at the altitude
    assert manifest["surface"]["model"] == "DSM" and manifest["surface"]["ground_from"] == "the DTM"
    again = run_batch(block["tif"], block["geojson"], tmp_path / "out", settings=settings, workers=1)
    assert again["resumed"] == 4  # the same model: nothing redone
    kept = run_batch(block["tif"], block["geojson"], tmp_path / "above", workers=1,
                     settings=Settings(points=200, dsm=str(block["dsm_file"]), dtm=str(block["dtm_file"]),
                                       heights_above_ground=True))
    las = laspy.read(str(tmp_path / "above/block.las"))
    assert abs(float(np.max(las.z)) - max(entry["top_height"] for entry in kept["buildings"])) < 0.05


@pytest.mark.slow
def test_a_changed_surface_model_redoes_the_buildings_on_resume(block, tmp_path):
    from engine.batch import Settings, run_batch

    dtm = write_raster(tmp_path / "dtm.tif", block["ground"])
    settings = Settings(points=200, dsm=str(block["dsm_file"]), dtm=str(dtm))
    first = run_batch(block["tif"], block["geojson"], tmp_path / "out", settings=settings, workers=1)
    write_raster(dtm, block["ground"] - 1.0)  # the same path, another ground: 1 m lower, so heights 1 m more
    again = run_batch(block["tif"], block["geojson"], tmp_path / "out", settings=settings, workers=1)
    assert again["resumed"] == 0
    for before, after in zip(first["buildings"], again["buildings"]):
        assert abs(after["base_altitude"] - (before["base_altitude"] - 1.0)) < 0.05
        assert abs(after["top_height"] - (before["top_height"] + 1.0)) < 0.05
