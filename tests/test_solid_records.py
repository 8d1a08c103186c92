"""A batch's LoD2 solids are what their records say: base, eave (the lowest roof vertex, where the walls end) and
top (the highest) within 1 cm, at satellite GSD and at the default one; hip roofs stay pitched at 0.5 m/px, flat
roofs stay flat; Set Building Heights (engine.heights.rule.edited_heights and rescaled_z, what the add-on calls)
moves a solid exactly onto the heights it is given."""
import json
import sys

import numpy as np
import pytest

from helpers import REPO
from engine.batch import Settings, run_batch
from engine.batch.buildings import Building
from engine.batch.writers import block_solid, heights_of_solid
from engine.heights.rule import Heights, edited_heights, rescaled_z
from engine.lod2.solid import ROOF, load_solid, solid_heights, solid_problem

sys.path.insert(0, str(REPO / "examples"))
from make_block import GSD, make_block  # noqa: E402

WITHIN = 0.01  # metres: a solid's heights against its record
FLAT_RISE = 0.3  # metres: a roof rising less than this above its walls is flat


def done_solids(out):
    manifest = json.loads((out / "manifest.json").read_text())
    return [(entry, load_solid(out / f"buildings/{entry['id']}.solid.npz"))
            for entry in manifest["buildings"] if entry["status"] == "done"]


@pytest.mark.slow
@pytest.mark.parametrize("gsd", [0.5, GSD])
def test_every_solid_of_a_block_has_its_records_base_eave_and_top(gsd, tmp_path):
    block = make_block(tmp_path / "input", count=9, gsd=gsd)
    run_batch(block["tif"], block["geojson"], tmp_path / "out", settings=Settings(points=1000, mesh=True), workers=1)
    solids = done_solids(tmp_path / "out")
    assert len(solids) == 9
    for entry, solid in solids:
        base, eave, top = solid_heights(solid)
        assert solid_problem(solid) is None
        assert (base, eave, top) == pytest.approx((entry["base_height"], entry["eave_height"], entry["top_height"]),
                                                  abs=WITHIN), entry["id"]
        # the drawn houses are hip-roofed: each keeps a pitched roof, at 0.5 m/px too
        assert top - eave >= FLAT_RISE and not solid.flat_fallback, (entry["id"], solid.warnings)


def crop_building(roof_rise: float, heights: Heights):
    """A 10 x 8 m house at 0.5 m/px in its crop, and a roof raster as the roof network gives it (model heights,
    source pixels: 75 at the eaves), a hip rising ``roof_rise`` of the full roof (70)."""
    import cv2

    mask = np.zeros((24, 28), bool)
    mask[4:20, 4:24] = True
    distance = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
    roof = np.where(mask, 75.0 + 70.0 * roof_rise * distance / distance.max(), 0.0)
    cloud = np.array([[5.0, -5.0, 0.0], [14.0, -12.0, 75.0 + 70.0 * roof_rise]])
    return Building("house", (100, 200), mask, heights, (0.0, 0.0), None), cloud, roof


TRANSFORM = (0.5, 0.0, 500000.0, 0.0, -0.5, 5540000.0)


def test_a_hip_roof_at_half_a_metre_a_pixel_is_pitched_from_its_eave_to_its_top():
    heights = Heights(eave=6.0, ridge=9.5, base=0.0)
    building, cloud, roof = crop_building(1.0, heights)
    solid = block_solid(building, cloud, roof, TRANSFORM, (500000.0, 5540000.0))
    assert not solid.flat_fallback and len(solid.planes) == 4 and solid_problem(solid) is None
    assert solid_heights(solid) == pytest.approx((0.0, 6.0, 9.5), abs=1e-9)
    assert heights_of_solid(heights, solid) == heights
    # the roof planes moved with the vertices: each face on its plane but where neighbours' heights closer than
    # half the plane tolerance (2 % of 10 m) were merged
    assert solid.roof_plane_distance() < 0.05


def test_a_roof_read_flat_is_flat_at_its_top_and_its_record_says_so():
    heights = Heights(eave=6.0, ridge=9.5, base=1.0)
    building, cloud, roof = crop_building(0.02, heights)
    solid = block_solid(building, cloud, roof, TRANSFORM, (500000.0, 5540000.0))
    assert solid_heights(solid) == pytest.approx((1.0, 9.5, 9.5), abs=1e-9) and solid_problem(solid) is None
    recorded = heights_of_solid(heights, solid)
    assert (recorded.base, recorded.eave, recorded.ridge) == (1.0, 9.5, 9.5)
    # Set Building Heights keeps it flat, at the eave asked for
    new = edited_heights(recorded, 4.0, 7.0)
    moved = moved_solid(solid, recorded, new)
    assert solid_heights(moved) == pytest.approx((1.0, 4.0, 4.0), abs=1e-9)


def moved_solid(solid, old: Heights, new: Heights):
    """What Set Building Heights does to a solid's vertices: rescaled_z, roof faces' vertices moved as roof."""
    from dataclasses import replace

    on_roof = np.zeros(len(solid.vertices), bool)
    on_roof[np.unique(solid.faces[solid.face_kinds == ROOF])] = True
    vertices = solid.vertices.copy()
    vertices[:, 2] = rescaled_z(vertices[:, 2], old, new, on_roof)
    return replace(solid, vertices=vertices)


def test_set_building_heights_moves_a_solid_exactly_onto_the_new_eave_and_top():
    heights = Heights(eave=6.0, ridge=9.5, base=0.0, source="image")
    building, cloud, roof = crop_building(1.0, heights)
    solid = block_solid(building, cloud, roof, TRANSFORM, (500000.0, 5540000.0))
    for eave, top in ((1.93, 2.39), (7.5, 12.0)):
        new = edited_heights(heights, eave, top)
        moved = moved_solid(solid, heights, new)
        assert solid_heights(moved) == pytest.approx((0.0, eave, top), abs=1e-9)
        assert solid_problem(moved) is None


def test_a_reconstructed_buildings_solid_has_the_heights_it_states():
    """``reconstruct --mesh-out`` (and the add-on's Mesh the Result): the solid of one building at true size
    tops out at its stated top and its walls end at its stated eave, as a batch's solids do."""
    from engine.lod2.solid import solid_from_reconstruction, solid_heights
    from engine.pipeline import reconstruct

    result = reconstruct(REPO / "examples" / "l_house.jpg", mask=REPO / "examples" / "l_house_mask.png", gsd=0.1,
                         eave_height=5.0, ridge_height=8.5, points=1000)
    base, eave, top = solid_heights(solid_from_reconstruction(result))
    assert (base, eave, top) == pytest.approx((0.0, 5.0, 8.5), abs=0.01)
    assert (result.settings["eave_height"], result.settings["top_height"]) == (5.0, 8.5)
