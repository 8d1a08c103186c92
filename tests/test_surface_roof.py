"""A surface model's roof shaping the cloud and the solid (engine.heights.surface.SurfaceModel.roof_raster) in
batch: drawn houses with a stepped roof, a chimney and a hole of no data in their nDSM are built with the step,
without the chimney, the hole filled; a cloud too sparse for the roof keeps the image's roof on its heights."""
import json

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from engine.geo.footprints import clean_polygon, rasterise, read_footprints
from engine.geo.orthophoto import read_orthophoto
from engine.heights import surface
from engine.heights.surface import open_surface_model
from engine.lod2.solid import load_solid
from test_surface_heights import CELL, write_raster
from make_block import CRS, ORIGIN, make_block  # noqa: E402 - test_surface_heights put examples/ on the path

LOW, HIGH, CHIMNEY = 4.0, 8.0, 14.0  # metres: the roof's west and east halves, a chimney on the east half
CHIMNEY_M = 0.75  # its side


def step_x(outline: np.ndarray) -> float:
    """Where a house's roof steps: the middle of its outline's x range."""
    return float((outline[:, 0].min() + outline[:, 0].max()) / 2)


def halves(outline: np.ndarray) -> tuple:
    """A point well inside the house's west half (where its nDSM has a hole) and one in its east half (its
    chimney)."""
    from shapely.geometry import box

    house, middle = Polygon(outline), step_x(outline)
    x0, y0, x1, y1 = house.bounds
    return tuple(np.asarray(house.intersection(box(*bounds)).buffer(-1.0).representative_point().coords[0])
                 for bounds in ((x0, y0, middle, y1), (middle, y0, x1, y1)))


def stepped_roofs(houses, shape) -> np.ndarray:
    """An nDSM (CELL metres, north-up from ORIGIN): each house LOW west of its step, HIGH east of it, a chimney
    CHIMNEY_M wide east of the step, and a hole of no data (NaN) on the west half."""
    ndsm = np.zeros(shape, np.float32)
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]]
    x, y = ORIGIN[0] + (cols + 0.5) * CELL, ORIGIN[1] - (rows + 0.5) * CELL

    def to_pixels(xy):
        return np.column_stack([(xy[:, 0] - ORIGIN[0]) / CELL, (ORIGIN[1] - xy[:, 1]) / CELL])

    for house in houses:
        outline = np.asarray(house["outline"])
        inside = rasterise(Polygon(outline), to_pixels, (0, 0), shape)
        (hole_x, hole_y), (chimney_x, chimney_y) = halves(outline)
        ndsm[inside] = np.where(x[inside] < step_x(outline), LOW, HIGH)
        ndsm[(np.abs(x - chimney_x) < CHIMNEY_M / 2) & (np.abs(y - chimney_y) < CHIMNEY_M / 2)] = CHIMNEY
        ndsm[(np.abs(x - hole_x) < 0.5) & (np.abs(y - hole_y) < 0.5)] = np.nan
    return ndsm


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    folder = tmp_path_factory.mktemp("surface_roof")
    drawn = make_block(folder, count=2)
    photo = read_orthophoto(drawn["tif"])
    shape = (int(round(photo.rgb.shape[0] * photo.gsd / CELL)), int(round(photo.rgb.shape[1] * photo.gsd / CELL)))
    ndsm = stepped_roofs(drawn["houses"], shape)
    return {**drawn, "photo": photo, "ndsm": write_raster(folder / "ndsm.tif", np.nan_to_num(ndsm, nan=-9999.0))}


def sparse_cloud(block, path, spacing: tuple):
    """A classified LAZ of the stepped roofs (class 6, no chimney) and the flat ground (class 2) on a grid
    ``spacing`` (x, y) metres apart."""
    import laspy

    photo = block["photo"]
    left, bottom, right, top = photo.bounds
    x, y = np.meshgrid(np.arange(left + spacing[0] / 2, right, spacing[0]),
                       np.arange(bottom + spacing[1] / 2, top, spacing[1]))
    x, y = x.ravel(), y.ravel()
    z = np.zeros(len(x))
    classes = np.full(len(x), 2, np.uint8)
    for house in block["houses"]:
        outline = np.asarray(house["outline"])
        inside = shapely.contains_xy(Polygon(outline), x, y)
        z[inside] = np.where(x[inside] < step_x(outline), LOW, HIGH)
        classes[inside] = 6
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.offsets, header.scales = [left, bottom, 0.0], [0.001, 0.001, 0.001]
    cloud = laspy.LasData(header)
    cloud.x, cloud.y, cloud.z, cloud.classification = x, y, z, classes
    cloud.write(str(path))
    return path


def run(block, out, **options) -> dict:
    from engine.batch import Settings, run_batch

    return run_batch(block["tif"], block["geojson"], out, settings=Settings(points=400, mesh=True, **options),
                     workers=1)


def test_the_ndsms_roof_shapes_the_solid_and_the_cloud_steps_and_all(block, tmp_path):
    import laspy

    manifest = run(block, tmp_path / "out", ndsm=str(block["ndsm"]))
    origin = np.asarray(manifest["origin"])
    las = laspy.read(str(tmp_path / "out/block.las"))
    for number, (entry, house) in enumerate(zip(manifest["buildings"], block["houses"])):
        assert entry["status"] == "done" and entry["height_source"] == "surface"
        assert entry["roof_source"] == "surface"
        record = json.loads((tmp_path / "out/buildings" / f"{entry['id']}.json").read_text())
        assert record["roof_source"] == "surface"
        assert abs(entry["top_height"] - HIGH) < 0.2  # the chimney's few cells do not make the top
        outline = np.asarray(house["outline"])
        middle = step_x(outline)
        solid = load_solid(tmp_path / "out/buildings" / f"{entry['id']}.solid.npz")
        # the roof over the hole (filled from the west half) and over the chimney (the east half's level)
        roof = solid.roof_heights_at(np.array(halves(outline)) - origin)
        assert np.allclose(roof, [LOW, HIGH], atol=0.3), roof
        assert len(solid.planes) == 2  # one plane a level: the step followed
        assert solid.vertices[:, 2].max() < HIGH + 0.3  # no tower
        # the cloud: its roof on the measured roof, its walls from the ground up to it
        x, y, z = (np.asarray(getattr(las, axis)) for axis in "xyz")
        mine = np.asarray(las.building) == number
        inner = mine & shapely.contains_xy(Polygon(outline).buffer(-0.5), x, y)
        west_half, east_half = inner & (x < middle - 0.5), inner & (x > middle + 0.5)
        assert z[west_half].max() < LOW + 0.3 and z[east_half].max() > HIGH - 0.3
        assert np.median(z[east_half & (z > 1.0)]) > HIGH - 0.3  # roof points at the east level, not mapped down
        assert z[mine].min() < 0.5  # walls reach the ground


def test_roof_raster_fills_holes_leaves_out_chimneys_and_green_and_says_its_coverage(block):
    photo = block["photo"]
    model = open_surface_model({"ndsm": block["ndsm"]}, CRS, photo.bounds)
    polygon = clean_polygon(read_footprints(block["geojson"], CRS)[0].geometry)[0]
    mask = rasterise(polygon, photo.to_pixels, (0, 0), photo.rgb.shape[:2])
    whole = (0, 0, mask.shape[1], mask.shape[0])
    roof, coverage = model.roof_raster(polygon, photo, whole, mask, top=HIGH)
    assert roof is not None and coverage > 0.95  # the 1 m hole is a few cells of no data
    assert (roof[mask] >= LOW - 0.01).all() and roof[mask].max() <= HIGH and (roof[~mask] == 0).all()
    before = surface.MIN_ROOF_COVERAGE
    surface.MIN_ROOF_COVERAGE = 1.0  # the hole now counts against it
    try:
        assert model.roof_raster(polygon, photo, whole, mask, top=HIGH)[0] is None
    finally:
        surface.MIN_ROOF_COVERAGE = before
        model.close()


def test_a_cloud_too_sparse_for_the_roof_keeps_the_images_roof_on_its_heights(block, tmp_path):
    # 0.8 points per m²: 80 % of the footprint's 1 m cells have one (its heights are read), a fifth of the roof
    # grid's 0.5 m cells
    cloud = sparse_cloud(block, tmp_path / "sparse.laz", spacing=(1.0, 1.25))
    photo = read_orthophoto(block["tif"])
    model = open_surface_model({"lidar": cloud}, CRS, photo.bounds)
    polygon = clean_polygon(read_footprints(block["geojson"], CRS)[0].geometry)[0]
    mask = rasterise(polygon, photo.to_pixels, (0, 0), photo.rgb.shape[:2])
    roof, coverage = model.roof_raster(polygon, photo, (0, 0, mask.shape[1], mask.shape[0]), mask, top=HIGH)
    model.close()
    assert roof is None and 0.15 < coverage < surface.MIN_ROOF_COVERAGE
    manifest = run(block, tmp_path / "out", lidar=str(cloud))
    for entry in manifest["buildings"]:
        assert entry["height_source"] == "surface" and entry["roof_source"] == "image"
        assert abs(entry["top_height"] - HIGH) < 0.2
        solid = load_solid(tmp_path / "out/buildings" / f"{entry['id']}.solid.npz")
        assert abs(solid.vertices[:, 2].max() - entry["top_height"]) < 0.05  # the image's roof on the model's top
