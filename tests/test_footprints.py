"""Footprints: rasterised exactly (a pixel is in when its centre is)."""
import numpy as np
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
