"""Footprints: GeoJSON, GeoPackage, Shapefile and OpenStreetMap give the same block; OSM's tags reach the
heights and the solid; rasterised exactly (a pixel is in when its centre is)."""
import json
import sys
from xml.sax.saxutils import quoteattr

import numpy as np
import pytest
import shapely
from shapely.affinity import rotate
from shapely.geometry import Polygon, box, shape

from helpers import REPO
from engine.batch import Settings, run_batch
from engine.batch.buildings import Building
from engine.batch.cues import building_heights_read
from engine.batch.plan import cut, plan_building
from engine.batch.writers import block_solid
from engine.core.files import read_ply
from engine.errors import EngineError
from engine.geo.footprints import rasterise, read_footprints
from engine.geo.orthophoto import read_orthophoto

sys.path.insert(0, str(REPO / "examples"))
from make_block import CRS, make_block  # noqa: E402

POINTS = 500
SHAPEFILE_FIELDS = {"roof:height": "roof_h", "building:levels": "levels", "roof:shape": "roof_shape"}  # 10 chars


def write_osm(path, ways):
    """A hand-written OpenStreetMap XML extract: [(lon-lat ring (closed), {tag: value})] as ways."""
    nodes, lines = [], []
    for number, (ring, tags) in enumerate(ways):
        refs = []
        for lon, lat in ring[:-1]:
            nodes.append(f'  <node id="{len(nodes) + 1}" lat="{lat!r}" lon="{lon!r}"/>')
            refs.append(len(nodes))
        lines.append(f'  <way id="{100 + number}">')
        lines += [f'    <nd ref="{ref}"/>' for ref in refs + refs[:1]]
        lines += [f"    <tag k={quoteattr(key)} v={quoteattr(str(value))}/>" for key, value in tags.items()]
        lines.append("  </way>")
    path.write_text("\n".join(['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="test">',
                               *nodes, *lines, "</osm>"]) + "\n")
    return path


def write_ogr(path, features, crs, driver, rename=None):
    """GeoJSON features (WGS 84) written with pyogrio's writer in ``crs``, properties as string fields."""
    import pyogrio.raw
    from pyproj import Transformer

    to_crs = Transformer.from_crs("EPSG:4326", crs, always_xy=True)
    rename = rename or {}
    names = sorted({key for feature in features for key in feature["properties"]} | {"id"})
    columns = [np.array([str(feature["id"]) if name == "id" else
                         (None if feature["properties"].get(name) is None else str(feature["properties"][name]))
                         for feature in features], dtype=object) for name in names]
    geometries = np.array([shapely.to_wkb(shapely.transform(shape(feature["geometry"]),
                                                            lambda xy: np.column_stack(to_crs.transform(*xy.T))))
                           for feature in features], dtype=object)
    pyogrio.raw.write(path, geometries, columns, [rename.get(name, name) for name in names], crs=crs,
                      geometry_type="Polygon", driver=driver)
    return path


@pytest.fixture(scope="module")
def formats(tmp_path_factory):
    """One block's footprints as GeoJSON, GeoPackage (in the image's CRS), Shapefile (WGS 84, short field
    names) and OpenStreetMap XML (with a park that is no building)."""
    folder = tmp_path_factory.mktemp("formats")
    block = make_block(folder, count=4)
    document = json.loads(open(block["geojson"]).read())
    for feature in document["features"]:  # OpenStreetMap's precision (GDAL's driver keeps 1e-7 degrees)
        feature["geometry"]["coordinates"] = np.round(feature["geometry"]["coordinates"], 7).tolist()
    document["features"][2]["properties"]["roof:shape"] = "gabled"
    document["features"][3]["properties"]["roof:shape"] = "flat"  # and no roof:height
    (folder / "block.geojson").write_text(json.dumps(document))
    features = document["features"]
    park = [[lon + 0.0003, lat] for lon, lat in features[0]["geometry"]["coordinates"][0]]
    return {"tif": block["tif"], "geojson": folder / "block.geojson",
            "gpkg": write_ogr(folder / "block.gpkg", features, CRS, "GPKG"),
            "shp": write_ogr(folder / "block.shp", features, "EPSG:4326", "ESRI Shapefile", SHAPEFILE_FIELDS),
            "osm": write_osm(folder / "block.osm", [(feature["geometry"]["coordinates"][0],
                                                     {"building": "house", **feature["properties"]})
                                                    for feature in features] + [(park, {"leisure": "park"})])}


def test_geopackage_shapefile_and_osm_footprints_give_the_block_geojson_gives(formats, tmp_path):
    fields = {"shp": {"roof_height": "roof_h", "levels": "levels", "roof_shape": "roof_shape"}}
    runs = {}
    for kind in ("geojson", "gpkg", "shp", "osm"):
        out = tmp_path / kind
        runs[kind] = run_batch(formats["tif"], formats[kind], out, id_field="name", workers=1,
                               settings=Settings(points=POINTS, batch_size=4, fields=fields.get(kind, {})))
        runs[kind]["clouds"] = [read_ply(out / entry["ply"])[0] for entry in runs[kind]["buildings"]]
    reference = runs["geojson"]
    assert reference["done"] == 4 and [entry["id"] for entry in reference["buildings"]] == \
        ["house_0", "house_1", "house_2", "house_3"]
    assert [entry["roof_shape"] for entry in reference["buildings"]] == [None, None, "gabled", "flat"]
    flat = reference["buildings"][3]
    assert flat["eave_height"] == flat["top_height"]  # roof:shape=flat: no roof rise
    for kind in ("gpkg", "shp", "osm"):
        run = runs[kind]
        assert run["origin"] == reference["origin"] and run["crs"] == reference["crs"], kind
        for ours, theirs in zip(run["buildings"], reference["buildings"]):
            # the neighbours' fallback weighs centroid distances, which each format's rings round apart in the
            # last digits: floats to 1e-9
            assert {k: pytest.approx(v, rel=1e-9) if isinstance(v, float) else v for k, v in ours.items()
                    if k != "centroid"} == {k: v for k, v in theirs.items() if k != "centroid"}, kind
            np.testing.assert_allclose(ours["centroid"], theirs["centroid"], atol=1e-6)
        for ours, theirs in zip(run["clouds"], reference["clouds"]):
            np.testing.assert_allclose(ours, theirs, atol=1e-4)


def test_osm_tags_reach_the_heights_and_min_height_the_solid(formats, tmp_path):
    """height with a unit, feet and inches, min_height, roof:shape; a value with two heights is not used
    and the building's warnings say why; the solid's walls start at min_height."""
    features = json.loads(formats["geojson"].read_text())["features"]
    rings = [feature["geometry"]["coordinates"][0] for feature in features]
    osm = write_osm(tmp_path / "tags.osm", [
        (rings[1], {"building": "yes", "height": "12 m", "min_height": "3", "roof:shape": "Hipped", "name": "a"}),
        (rings[2], {"building": "yes", "height": "40'", "name": "b"}),
        (rings[3], {"building": "yes", "height": "12;14", "building:levels": "3", "name": "c"}),
        (rings[0], {"building": "no", "name": "not a building"})])
    photo = read_orthophoto(formats["tif"])
    found = read_footprints(osm, photo.crs, id_field="name")
    assert [footprint.id for footprint in found] == ["a", "b", "c"]
    assert found[0].attributes["roof:shape"] == "Hipped" and found[0].attributes["osm_way_id"] == "100"
    plans = [plan_building(footprint, index, photo, Settings()) for index, footprint in enumerate(found)]
    pixels = [cut(plan, photo) for plan in plans]
    a, b, c = (building_heights_read(plan, cut_out, photo.gsd, Settings(), None) for plan, cut_out in zip(plans, pixels))
    assert (a.base, a.ridge, a.roof_shape, a.source) == (3.0, 12.0, "hipped", "attributes")
    assert b.ridge == pytest.approx(40 * 0.3048)
    assert c.eave == 9.0 and c.notes == ("height='12;14' not used: several values (OSM's ';'): give one",)
    # The solid of "a" from a roof raster as the roof network gives it (source pixels): walls from 3 m.
    building = Building(plans[0].id, plans[0].crop[:2], pixels[0].mask, a, plans[0].centroid, None)
    roof_pixels = np.where(building.mask, 120.0, 0.0)
    cloud = np.array([[0.0, 0.0, 0.0], [1.0, -1.0, 145.0]])
    solid = block_solid(building, cloud, roof_pixels, photo.transform, (0.0, 0.0))
    assert solid.vertices[:, 2].min() == pytest.approx(3.0) and solid.vertices[:, 2].max() <= 12.0 + 1e-6


def test_unreadable_files_layers_without_polygons_and_missing_crs_are_one_line_each(formats, tmp_path):
    import pyogrio.raw

    garbage = tmp_path / "garbage.gpkg"
    garbage.write_text("not a geopackage")
    with pytest.raises(EngineError, match="cannot be read as GeoPackage"):
        read_footprints(garbage, CRS)
    points = tmp_path / "points.gpkg"
    pyogrio.raw.write(points, np.array([shapely.to_wkb(shapely.Point(1, 2))], dtype=object), [], [], crs=CRS,
                      geometry_type="Point", driver="GPKG")
    with pytest.raises(EngineError, match="no layer of polygons"):
        read_footprints(points, CRS)
    formats["shp"].with_suffix(".prj").rename(tmp_path / "moved.prj")
    try:
        with pytest.raises(EngineError, match="no CRS"):
            read_footprints(formats["shp"], CRS)
    finally:
        (tmp_path / "moved.prj").rename(formats["shp"].with_suffix(".prj"))
    with pytest.raises(EngineError, match="not found"):
        read_footprints(tmp_path / "missing.osm", CRS)
    with pytest.raises(EngineError, match="OpenStreetMap's WGS 84"):
        read_footprints(formats["osm"], None)


def identity(xy):  # CRS coordinates that are already the orthophoto's pixels (edges at integers)
    return np.asarray(xy, dtype=np.float64)


def centres_inside(polygon, origin, shape) -> np.ndarray:
    return np.array([[polygon.contains(shapely.Point(origin[0] + c + 0.5, origin[1] + r + 0.5))
                      for c in range(shape[1])] for r in range(shape[0])])


def test_a_20_by_20_pixel_square_rasterises_to_400_pixels():
    mask = rasterise(box(10, 10, 30, 30), identity, (5, 5), (40, 40))
    assert mask.sum() == 400
    assert mask[5:25, 5:25].all()  # pixels 10..29 of the orthophoto, 5..24 of the crop


def test_rotated_concave_and_holed_polygons_agree_with_shapely_at_every_pixel_centre():
    rotated = rotate(box(12.3, 8.7, 31.9, 22.1), 27.0, origin="centroid")
    concave = Polygon([(6.2, 5.1), (34.6, 5.9), (33.8, 30.3), (22.4, 30.1), (21.7, 16.8), (7.1, 17.4)])
    holed = Polygon(box(4.5, 4.5, 35.5, 33.5).exterior.coords, [box(12.25, 11.75, 24.6, 20.4).exterior.coords])
    for polygon in (rotated, concave, holed):
        mask = rasterise(polygon, identity, (2, 1), (36, 40))
        np.testing.assert_array_equal(mask, centres_inside(polygon, (2, 1), (36, 40)))
        assert abs(mask.sum() - polygon.area) < polygon.length  # within the outline's pixels


def test_a_solid_with_a_base_stands_on_it():
    """min_height: the ground face and the walls' foot at the base, the roof where it was, still closed."""
    from engine.lod2.solid import GROUND, WALL, build_solid, solid_problem

    mask = np.zeros((60, 80), bool)
    mask[10:50, 10:70] = True
    rows, cols = np.mgrid[0:60, 0:80]
    roof = np.where(mask, 12.0 - 0.1 * np.abs(rows - 29.5), 0.0)  # a gable from 10 m to 12 m
    for steps in (True, False):
        solid = build_solid(mask, 0.5, roof_heights=roof, base=4.0, roof_steps=steps)
        assert solid_problem(solid) is None and not solid.flat_fallback
        vertices, ground = solid.part(GROUND)
        np.testing.assert_allclose(vertices[np.unique(ground)][:, 2], 4.0)
        _, walls = solid.part(WALL)
        assert vertices[np.unique(walls)][:, 2].min() == 4.0
        assert vertices[:, 2].max() == pytest.approx(12.0, abs=0.25)
        # From the base at 4 m to a roof 11 m high on average over 30 x 20 m.
        assert solid.to_trimesh().volume == pytest.approx(30 * 20 * 7, rel=0.05)
    flat = build_solid(mask, 0.5, roof_heights=np.where(mask, 3.0, 0.0), base=4.0)  # a roof below the base
    assert flat.flat_fallback and solid_problem(flat) is None and flat.vertices[:, 2].min() == 4.0


def write_features(path, features, **member):
    path.write_text(json.dumps({"type": "FeatureCollection", **member, "features": features}))
    return path


def square_feature(number, properties, **member):
    x = 500000.0 + 20 * number
    ring = [[x, 5539990.0], [x + 10, 5539990.0], [x + 10, 5539980.0], [x, 5539980.0], [x, 5539990.0]]
    return {"type": "Feature", **member, "properties": properties, "geometry": {"type": "Polygon", "coordinates": [ring]}}


@pytest.mark.parametrize("features, expected, choice", [
    # The features' own ids, where each has one, no two alike.
    ([square_feature(0, {"osm_id": 7}, id="w/1"), square_feature(1, {"osm_id": 8}, id="w/2")],
     ["w_1", "w_2"], (None, "feature")),
    # Else the first id-like property naming each once: osm_id before name, whatever their order in the file.
    ([square_feature(0, {"name": "a", "osm_id": 7}), square_feature(1, {"name": "b", "osm_id": 8})],
     ["7", "8"], ("osm_id", "detected")),
    # osm_id given twice (and a feature id missing): name it is; a measurement never names a building.
    ([square_feature(0, {"area": 1.5, "osm_id": 7, "name": "a"}, id=3), square_feature(1, {"area": 2.5, "osm_id": 7,
                                                                                         "name": "b"})],
     ["a", "b"], ("name", "detected")),
    # An empty value is no id: ref, an id-like name, is empty on one; levels, unique, is no id-like name.
    ([square_feature(0, {"ref": "", "levels": 2}), square_feature(1, {"ref": "r2", "levels": 3})],
     ["building_00000", "building_00001"], (None, "order")),
])
def test_ids_come_from_the_features_or_the_first_property_naming_each_once(tmp_path, features, expected, choice):
    path = write_features(tmp_path / "f.geojson", features, crs={"type": "name", "properties": {"name": CRS}})
    found = read_footprints(path, CRS)
    assert [footprint.id for footprint in found] == expected
    assert (found.ids.field, found.ids.source) == choice


def test_the_id_field_overrides_the_detected_ids_and_ogr_layers_detect_theirs(formats):
    found = read_footprints(formats["geojson"], CRS)  # make_block's features carry their own ids
    assert [footprint.id for footprint in found] == ["H0000", "H0001", "H0002", "H0003"]
    assert found.ids.as_dict() == {"id_field": None, "id_from": "feature"}
    named = read_footprints(formats["geojson"], CRS, id_field="name")
    assert [footprint.id for footprint in named] == ["house_0", "house_1", "house_2", "house_3"]
    assert named.ids.as_dict() == {"id_field": "name", "id_from": "given"}
    # A GeoPackage's feature ids number its rows: its id column (the GeoJSON's feature ids) is found instead.
    layer = read_footprints(formats["gpkg"], CRS)
    assert [footprint.id for footprint in layer] == ["H0000", "H0001", "H0002", "H0003"]
    assert layer.ids.as_dict() == {"id_field": "id", "id_from": "detected"}
    osm = read_footprints(formats["osm"], CRS)  # OpenStreetMap's own: way/N
    assert [footprint.id for footprint in osm] == ["way_100", "way_101", "way_102", "way_103"]
    assert osm.ids.source == "feature"
