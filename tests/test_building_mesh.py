"""LoD2 solids (engine.lod2) from clouds the tests make: gable, L-shaped hip, courtyard, degenerate."""
import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import trimesh

from helpers import EXAMPLE_IMAGE, EXAMPLE_MASK, REPO
from engine.errors import EngineError
from engine.lod2.cityjson import city_json, write_cityjson
from engine.lod2.export import write_merged_glb, write_mesh
from engine.lod2.solid import GROUND, ROOF, WALL, build_solid, solid_problem

SCHEMA = json.loads((Path(__file__).parent / "data" / "cityjson_lod2_solid.schema.json").read_text())
EAVE, SLOPE = 75.0, 1.4  # the dataset's eave height; 1.4 units of rise per unit of run


def boxes_mask(shape, boxes):
    mask = np.zeros(shape, dtype=bool)
    for r0, r1, c0, c1 in boxes:
        mask[r0:r1, c0:c1] = True
    return mask


def hip_heights(rows, cols, boxes):
    """The union of hip-roofed wings (each rising from its own outline): the highest wing over each point."""
    height = np.zeros(np.broadcast(rows, cols).shape)
    for r0, r1, c0, c1 in boxes:
        inside = (rows >= r0) & (rows < r1) & (cols >= c0) & (cols < c1)
        run = np.minimum.reduce([rows - r0, r1 - rows, cols - c0, c1 - cols])
        height = np.maximum(height, np.where(inside, EAVE + SLOPE * np.clip(run, 0, None), 0.0))
    return height


def gable_heights(rows, cols, box):
    r0, r1, c0, c1 = box
    return EAVE + SLOPE * ((r1 - r0) / 2 - np.abs(rows - (r0 + r1) / 2))


def sample_cloud(mask, heights_of, count=10000, noise=1.0, seed=0, pixel_size=1.0):
    """A cloud like a reconstruction's: half on the roof (with noise), a quarter on the ground, a quarter on walls."""
    rng = np.random.default_rng(seed)
    rows, cols = np.nonzero(mask)
    roof = rng.integers(0, len(rows), count // 2)
    r, c = rows[roof] + rng.random(len(roof)), cols[roof] + rng.random(len(roof))
    roof_points = np.column_stack([c, -r, heights_of(r, c) + rng.normal(0, noise, len(roof))])
    ground = rng.integers(0, len(rows), count // 4)
    ground_points = np.column_stack([cols[ground] + rng.random(len(ground)), -(rows[ground] + rng.random(len(ground))),
                                     np.zeros(len(ground))])
    edge = mask & ~np.pad(mask, 1)[2:, 1:-1] | mask & ~np.pad(mask, 1)[:-2, 1:-1]
    er, ec = np.nonzero(edge)
    wall = rng.integers(0, len(er), count // 4)
    wall_points = np.column_stack([ec[wall] + rng.random(len(wall)), -(er[wall] + rng.random(len(wall))),
                                   rng.random(len(wall)) * EAVE])
    return np.concatenate([roof_points, ground_points, wall_points]) * pixel_size


def assert_closed(solid):
    assert solid_problem(solid) is None
    mesh = solid.to_trimesh()
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    # Walls are vertical, the ground is flat at z = 0, nothing lies below it.
    _, walls = solid.part(WALL)
    a, b, c = (solid.vertices[walls[:, k], :2] for k in range(3))
    across = np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    assert len(walls) and across.max() < 1e-6  # seen from above, a wall triangle is a line: it stands upright
    assert np.allclose(solid.vertices[np.unique(solid.part(GROUND)[1])][:, 2], 0.0)
    assert solid.vertices[:, 2].min() >= 0.0
    return mesh


def covering_kinds(solid, point):
    """The kinds of the triangles whose projection onto the ground contains the 2-D point."""
    a, b, c = (solid.vertices[solid.faces[:, k], :2] for k in range(3))
    p = np.asarray(point)

    def side(u, v):
        return (v[:, 0] - u[:, 0]) * (p[1] - u[:, 1]) - (v[:, 1] - u[:, 1]) * (p[0] - u[:, 0])

    s1, s2, s3 = side(a, b), side(b, c), side(c, a)
    inside = ((s1 > 0) & (s2 > 0) & (s3 > 0)) | ((s1 < 0) & (s2 < 0) & (s3 < 0))
    return sorted(set(solid.face_kinds[inside].tolist()))


def test_gable_house_has_two_planes_and_its_ridge_reaches_the_gable_walls():
    box = (50, 150, 40, 240)  # rows, cols: ridge along x at row 100
    mask = boxes_mask((200, 300), [box])
    solid = build_solid(mask, 1.0, points=sample_cloud(mask, lambda r, c: gable_heights(r, c, box)))
    assert_closed(solid)
    assert not solid.flat_fallback and len(solid.planes) == 2
    roof = solid.vertices[np.unique(solid.part(ROOF)[1])]
    ridge = roof[roof[:, 2] > EAVE + 0.8 * SLOPE * 50]
    # Exactly the two ridge ends, on the gable walls (x = 40 and 240), at row 100, near the ridge height 145.
    assert len(ridge) == 2
    np.testing.assert_allclose(np.sort(ridge[:, 0]), [40.0, 240.0], atol=1.5)
    np.testing.assert_allclose(ridge[:, 1], -100.0, atol=1.5)
    np.testing.assert_allclose(ridge[:, 2], EAVE + SLOPE * 50, atol=3.0)
    assert solid.roof_plane_distance() < 0.5
    assert len(solid.faces) <= 24


def test_l_shaped_hip_house_has_six_planes_and_ridges_down_each_wing():
    wings = [(40, 80, 40, 240), (40, 240, 40, 80)]  # a 40-wide wing east and one south, sharing a corner
    mask = boxes_mask((300, 300), wings)
    solid = build_solid(mask, 1.0, points=sample_cloud(mask, lambda r, c: hip_heights(r, c, wings)))
    assert_closed(solid)
    assert not solid.flat_fallback and len(solid.planes) == 6
    roof = solid.vertices[np.unique(solid.part(ROOF)[1])]
    top = roof[roof[:, 2] > EAVE + 0.8 * SLOPE * 20]
    # Ridge vertices sit on a wing's centre line (row 60 or column 60), at the ridge height 103.
    on_east = np.abs(top[:, 1] + 60.0) < 3.0
    on_south = np.abs(top[:, 0] - 60.0) < 3.0
    assert np.all(on_east | on_south)
    assert top[on_east, 0].max() > 210 and top[on_south, 1].min() < -210  # ridges run down both wings
    np.testing.assert_allclose(top[:, 2], EAVE + SLOPE * 20, atol=3.0)
    # Eave corners stay at the eave height: walls are level along the outline.
    ground = solid.vertices[np.unique(solid.part(GROUND)[1])]
    assert len(ground) <= 12  # 6 outline corners, plus the two hip ends' ridge ends are not on the outline
    assert solid.roof_plane_distance() < 3.0


@pytest.mark.parametrize("boxes, planes", [([(3, 19, 3, 23)], 4), ([(3, 17, 3, 29)], 4),
                                           ([(3, 13, 3, 27), (3, 25, 17, 27)], 6)])
def test_a_hip_house_of_satellite_pixels_keeps_its_pitched_roof(boxes, planes):
    """At 0.5 m/px a 10 x 8 m house is 20 x 16 px, a hip face a few dozen: fitted on a finer grid it keeps its
    planes (on its own pixels 57 of 100 drawn hip houses fell back to a flat roof)."""
    mask = boxes_mask((30, 32), boxes)
    rows, cols = np.mgrid[0:30, 0:32] + 0.5
    heights = np.where(mask, hip_heights(rows, cols, boxes) / 5.0 - 9.0, 0.0)  # metres: eaves at 6, 30 degrees
    solid = build_solid(mask, 0.5, roof_heights=heights)
    assert not solid.flat_fallback and len(solid.planes) == planes, solid.warnings
    assert_closed(solid)
    assert solid.vertices[:, 2].max() - solid.vertices[np.unique(solid.part(ROOF)[1]), 2].min() > 0.3


def test_exact_height_raster_gives_exactly_planar_faces():
    wings = [(40, 80, 40, 240), (40, 240, 40, 80)]
    mask = boxes_mask((300, 300), wings)
    rows, cols = np.indices(mask.shape)
    heights = np.where(mask, hip_heights(rows + 0.5, cols + 0.5, wings), 0.0)
    solid = build_solid(mask, 0.25, roof_heights=heights * 0.25)  # metres: a quarter metre per pixel
    assert_closed(solid)
    assert len(solid.planes) == 6
    assert solid.roof_plane_distance() < 1e-6
    # Moved into a CRS (a block's frame, an image's transform), the planes follow the vertices.
    moved = solid.moved((2.0, 0.5), (500000.0, 5540000.0))
    assert moved.roof_plane_distance() < 1e-6 and solid_problem(moved) is None
    np.testing.assert_allclose(moved.vertices[:, 0], solid.vertices[:, 0] * 2.0 + 500000.0)
    # True size: the footprint's area in square metres.
    mesh = solid.to_trimesh()
    assert mesh.area_faces[solid.face_kinds == GROUND].sum() == pytest.approx(mask.sum() * 0.25 ** 2, rel=0.01)


def test_two_flat_roof_levels_are_joined_by_a_vertical_step():
    mask = boxes_mask((140, 240), [(20, 120, 20, 220)])
    rows, cols = np.indices(mask.shape)
    heights = np.where(mask, np.where(cols < 120, 60.0, 100.0), 0.0)  # west half low, east half high
    solid = build_solid(mask, 1.0, roof_heights=heights)
    assert_closed(solid)
    assert sorted(np.round(solid.planes[:, 2])) == [60.0, 100.0]
    assert solid.roof_plane_distance() < 1e-6
    roof = solid.vertices[np.unique(solid.part(ROOF)[1])]
    assert sorted(np.unique(np.round(roof[:, 2]))) == [60.0, 100.0]
    # The step: a wall standing at the boundary x = 120 from the low roof (60) up to the high one (100).
    step = [s for s in solid.surfaces if s.kind == WALL and np.allclose(solid.vertices[s.rings[0], 0], 120.0, atol=1.0)]
    assert len(step) == 1
    np.testing.assert_allclose(np.unique(np.round(solid.vertices[step[0].rings[0], 2], 6)), [60.0, 100.0])
    assert solid.to_trimesh().volume == pytest.approx(100 * 100 * 60 + 100 * 100 * 100, rel=0.01)


def test_courtyard_keeps_its_hole():
    mask = boxes_mask((220, 220), [(20, 200, 20, 200)])
    mask[80:140, 80:140] = False  # a 60 x 60 courtyard
    flat = lambda r, c: np.full(np.shape(r), 90.0)  # noqa: E731
    solid = build_solid(mask, 1.0, points=sample_cloud(mask, flat))
    mesh = assert_closed(solid)
    assert mesh.euler_number == 0  # a ring: genus 1
    assert mesh.volume == pytest.approx(mask.sum() * 90.0, rel=0.02)
    # Nothing covers the courtyard's middle, the ring's own middle is covered by ground and roof.
    assert covering_kinds(solid, (110.0, -110.0)) == []
    assert covering_kinds(solid, (50.0, -110.0)) == [GROUND, ROOF]


@pytest.mark.parametrize("cloud", ["too_few_points", "no_planes"])
def test_degenerate_cloud_falls_back_to_a_flat_roof_with_a_warning(cloud):
    mask = boxes_mask((120, 160), [(20, 100, 30, 130)])
    rng = np.random.default_rng(3)
    if cloud == "too_few_points":
        points = np.array([[50.0, -50.0, 80.0], [60.0, -60.0, 90.0]])
    else:  # heights scattered at random: nothing planar to find
        rows, cols = np.nonzero(mask)
        pick = rng.integers(0, len(rows), 4000)
        points = np.column_stack([cols[pick] + 0.5, -(rows[pick] + 0.5), rng.uniform(40, 140, len(pick))])
    solid = build_solid(mask, 1.0, points=points)
    assert solid.flat_fallback and solid.warnings
    assert any("flat roof" in warning for warning in solid.warnings)
    assert_closed(solid)
    roof = solid.vertices[np.unique(solid.part(ROOF)[1])]
    assert np.ptp(roof[:, 2]) == 0.0
    assert len(solid.faces) == 2 + 8 + 2  # a box: 2 ground, 8 wall, 2 roof triangles


def test_bad_inputs_are_one_clear_error():
    with pytest.raises(EngineError, match="empty"):
        build_solid(np.zeros((50, 50), bool), 1.0, points=np.zeros((10, 3)))
    mask = boxes_mask((50, 50), [(10, 40, 10, 40)])
    with pytest.raises(EngineError, match="differ in size"):
        build_solid(mask, 1.0, roof_heights=np.ones((10, 10)))
    with pytest.raises(EngineError, match="pixel size"):
        build_solid(mask, 0.0, roof_heights=np.ones((50, 50)))
    with pytest.raises(EngineError, match=".obj, .ply or .glb"):
        write_mesh(build_solid(mask, 1.0, roof_heights=np.where(mask, 10.0, 0.0)), "/tmp/aim2pc_never.stl")


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "engine", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=300)


def load_face_count(path: Path) -> int:
    loaded = trimesh.load(path, process=False)
    if isinstance(loaded, trimesh.Scene):
        return sum(len(geometry.faces) for geometry in loaded.geometry.values())
    return len(loaded.faces)


@pytest.mark.slow
def test_mesh_out_writes_all_three_formats_that_load_back(tmp_path, tiny_checkpoint):
    outputs = [tmp_path / f"house.{suffix}" for suffix in ("obj", "ply", "glb")]
    counts = []
    for out in outputs:
        done = run_cli("reconstruct", EXAMPLE_IMAGE, "--mask", EXAMPLE_MASK, "--checkpoint", tiny_checkpoint,
                       "--points", 3000, "--steps", 1, "--out", tmp_path / "house.ply.cloud.ply", "--mesh-out", out)
        assert done.returncode == 0, done.stderr
        assert f"wrote the building solid to {out}" in done.stdout
        counts.append(int(done.stdout.split(f"{out} (")[1].split(" triangles")[0]))
    assert (tmp_path / "house.mtl").is_file()
    assert [load_face_count(out) for out in outputs] == counts
    # Labels survive: PLY's per-face kind, OBJ's groups, GLB's nodes.
    ply_kinds = trimesh.load(outputs[1], process=False).metadata["_ply_raw"]["face"]["data"]["kind"]
    assert set(np.unique(ply_kinds)) == {GROUND, WALL, ROOF}
    obj_text = outputs[0].read_text()
    assert all(f"usemtl {kind}" in obj_text for kind in ("ground", "wall", "roof"))
    assert sorted(trimesh.load(outputs[2]).geometry) == ["ground", "roof", "wall"]


def test_bad_mesh_name_is_refused_before_any_work(tmp_path, tiny_checkpoint):
    done = run_cli("reconstruct", EXAMPLE_IMAGE, "--mask", EXAMPLE_MASK, "--checkpoint", tiny_checkpoint,
                   "--out", tmp_path / "cloud.ply", "--mesh-out", tmp_path / "house.stl")
    assert done.returncode == 2 and ".obj, .ply or .glb" in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_cityjson_validates_and_describes_each_surface(tmp_path):
    gable_box = (50, 150, 40, 240)
    gable_mask = boxes_mask((200, 300), [gable_box])
    courtyard = boxes_mask((220, 220), [(20, 200, 20, 200)])
    courtyard[80:140, 80:140] = False
    solids = {"gable": build_solid(gable_mask, 0.1, points=sample_cloud(
                  gable_mask, lambda r, c: gable_heights(r, c, gable_box), pixel_size=0.1)),
              "courtyard": build_solid(courtyard, 0.1, roof_heights=np.where(courtyard, 9.0, 0.0))}
    path = tmp_path / "block.city.json"
    write_cityjson(solids, path, reference_system="https://www.opengis.net/def/crs/EPSG/0/7415")
    document = json.loads(path.read_text())
    jsonschema.validate(document, SCHEMA)
    assert document["version"] == "2.0" and sorted(document["CityObjects"]) == ["courtyard", "gable"]
    vertices = np.array(document["vertices"]) * document["transform"]["scale"] + document["transform"]["translate"]
    for name, solid in solids.items():
        geometry = document["CityObjects"][name]["geometry"][0]
        shell = geometry["boundaries"][0]
        types = [geometry["semantics"]["surfaces"][v]["type"] for v in geometry["semantics"]["values"][0]]
        assert len(types) == len(shell) == len(solid.surfaces)
        assert {"GroundSurface", "WallSurface", "RoofSurface"} == set(types)
        for surface, kind in zip(shell, types):
            outer = vertices[surface[0]]
            # Newell's normal of the outer ring: roofs face up, the ground down, walls sideways.
            normal = np.sum(np.cross(outer, np.roll(outer, -1, axis=0)), axis=0)
            normal /= np.linalg.norm(normal)
            expected = {"RoofSurface": normal[2] > 0.3, "GroundSurface": normal[2] < -0.999,
                        "WallSurface": abs(normal[2]) < 1e-3}
            assert expected[kind], (name, kind, normal)
        if name == "courtyard":
            ground = shell[types.index("GroundSurface")]
            assert len(ground) == 2  # the outline and the courtyard's hole
    jsonschema.validate(city_json(solids, units="source pixels"), SCHEMA)


def test_merged_glb_holds_every_building(tmp_path):
    mask = boxes_mask((60, 60), [(10, 50, 10, 50)])
    solids = {f"house {k}": build_solid(mask, 1.0, roof_heights=np.where(mask, 10.0 + k, 0.0)) for k in range(3)}
    path = write_merged_glb(solids, tmp_path / "block.glb")
    loaded = trimesh.load(path)
    assert len(loaded.geometry) == 9
    assert sum(len(g.faces) for g in loaded.geometry.values()) == sum(len(s.faces) for s in solids.values())
