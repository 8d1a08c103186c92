"""Footprints: rasterised exactly (a pixel is in when its centre is)."""
import numpy as np
import pytest
import shapely
from shapely.affinity import rotate
from shapely.geometry import Polygon, box

from engine.geo.footprints import rasterise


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
        assert solid.to_trimesh().volume == pytest.approx(30 * 20 * 7, rel=0.05)  # from the base at 4 m to a roof 11 m high on average
    flat = build_solid(mask, 0.5, roof_heights=np.where(mask, 3.0, 0.0), base=4.0)  # a roof below the base
    assert flat.flat_fallback and solid_problem(flat) is None and flat.vertices[:, 2].min() == 4.0
