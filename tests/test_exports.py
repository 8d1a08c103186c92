"""The exports as other tools read them: GLB and OBJ +Y up, PLY z up, each imported into Blender standing on its
footprint over its cloud (batch's OBJ too); the Khronos glTF validator; CityJSON 2.0 in the image's CRS with planar polygons,
through cjio; the LAS's CRS as WKT1."""
import json
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest
import trimesh

from helpers import EXAMPLE_IMAGE, EXAMPLE_MASK, REPO
from engine.batch import Settings, run_batch
from engine.core.files import read_ply, write_ply
from engine.lod2.cityjson import PLANARITY_TOLERANCE, city_json, worst_off_plane
from engine.lod2.export import write_merged_glb, write_mesh, y_up
from engine.lod2.solid import build_solid

sys.path.insert(0, str(REPO / "examples"))
from make_block import make_block  # noqa: E402

SCHEMA = json.loads((Path(__file__).parent / "data" / "cityjson_lod2_solid.schema.json").read_text())
VALIDATOR = REPO / "tests" / "tools" / "validate_gltf.js"
HOUSE_CRS, HOUSE_CORNER, HOUSE_GSD = "EPSG:32616", (400000.0, 4600000.0), 0.1


def gable_solid(height=8.0):
    mask = np.zeros((80, 120), bool)
    mask[10:70, 10:110] = True
    rows = np.arange(80)[:, None] + 0.5
    roof = np.where(mask, height + 0.1 * (30 - np.abs(rows - 40)), 0.0)
    return build_solid(mask, 0.1, roof_heights=roof)


@pytest.fixture(scope="module")
def block_run(tmp_path_factory):
    block = make_block(tmp_path_factory.mktemp("block"), count=6, world_file=True)
    out = tmp_path_factory.mktemp("block_run")
    manifest = run_batch(block["tif"], block["geojson"], out, workers=1, limit=3,
                         settings=Settings(points=1000, mesh=True, mesh_formats="glb,obj", cityjson=True))
    return out, manifest


@pytest.fixture(scope="module")
def house(tmp_path_factory):
    """The bundled example photo as an EPSG:32616 GeoTIFF, reconstructed (bundled model) as ``reconstruct
    --mesh-out --cityjson-out`` does: its cloud, its solid as GLB, OBJ and PLY, and its CityJSON."""
    from engine.cli.reconstruct import georeference, solid_of, write_solid_outputs
    from engine.geo.orthophoto import write_geotiff
    from engine.pipeline import reconstruct

    folder = tmp_path_factory.mktemp("house")
    rgb = cv2.cvtColor(cv2.imread(str(EXAMPLE_IMAGE)), cv2.COLOR_BGR2RGB)
    image = folder / "house.tif"
    write_geotiff(image, rgb, (HOUSE_GSD, 0.0, HOUSE_CORNER[0], 0.0, -HOUSE_GSD, HOUSE_CORNER[1]), HOUSE_CRS)
    photo = georeference(image)
    result = reconstruct(image, mask=EXAMPLE_MASK, gsd=photo.gsd, points=2000, steps=1)
    write_ply(folder / "cloud.ply", result.points)
    solid = solid_of(result)
    write_solid_outputs(result, solid, folder / "house.glb", folder / "house.city.json", "metres", photo)
    for suffix in ("obj", "ply"):
        write_solid_outputs(result, solid, folder / f"house.{suffix}", None, "metres", photo)
    return folder, result


def test_glb_and_obj_are_y_up_and_ply_is_z_up(tmp_path):
    solid = gable_solid()
    for suffix in ("glb", "obj", "ply"):
        write_mesh(solid, tmp_path / f"house.{suffix}")
    write_merged_glb({"a": solid}, tmp_path / "block.glb")
    upright = trimesh.Trimesh(y_up(solid.vertices), solid.faces, process=False)
    for name in ("house.glb", "house.obj", "block.glb"):
        loaded = trimesh.load(tmp_path / name, force="mesh", process=False)
        np.testing.assert_allclose(loaded.bounds, upright.bounds, atol=1e-5)
        # Height along +Y; the engine's y (north) along -Z.
        assert loaded.bounds[1, 1] == pytest.approx(solid.vertices[:, 2].max(), abs=1e-5)
        assert loaded.bounds[0, 2] == pytest.approx(-solid.vertices[:, 1].max(), abs=1e-5)
        loaded.merge_vertices()
        assert loaded.is_watertight and loaded.volume > 0  # a rotation: the faces still face outwards
    ply = trimesh.load(tmp_path / "house.ply", process=False)
    np.testing.assert_allclose(ply.bounds, solid.to_trimesh().bounds, atol=1e-5)


def gltf_report(path: Path) -> dict:
    if shutil.which("node") is None or not (VALIDATOR.parent / "node_modules" / "gltf-validator").is_dir():
        pytest.skip("the Khronos glTF validator needs node and `npm ci --prefix tests/tools` (.ci/run does both)")
    done = subprocess.run(["node", str(VALIDATOR), str(path)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_every_glb_passes_the_khronos_validator(block_run, tmp_path):
    out, manifest = block_run
    solid = gable_solid()
    files = [write_mesh(solid, tmp_path / "house.glb"), write_merged_glb({"a": solid, "b": solid}, tmp_path / "m.glb"),
             out / "block.glb", *(out / f"buildings/{b['id']}.glb" for b in manifest["buildings"]
                                  if b["status"] == "done")]
    for path in files:
        issues = gltf_report(path)["issues"]
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, (path.name, issues["messages"])


def cityjson_vertices(document) -> np.ndarray:
    return np.asarray(document["vertices"]) * document["transform"]["scale"] + document["transform"]["translate"]


def object_vertices(document, name) -> np.ndarray:
    vertices = cityjson_vertices(document)
    shell = document["CityObjects"][name]["geometry"][0]["boundaries"][0]
    return vertices[np.unique(np.concatenate([np.concatenate(surface) for surface in shell]))]


def test_the_block_cityjson_is_in_the_crs_with_each_buildings_heights_and_planar_polygons(block_run):
    out, manifest = block_run
    done = [b for b in manifest["buildings"] if b["status"] == "done"]
    block = json.loads((out / "block.city.json").read_text())
    jsonschema.validate(block, SCHEMA)
    assert block["metadata"]["referenceSystem"] == "https://www.opengis.net/def/crs/EPSG/0/32633"
    assert sorted(block["CityObjects"]) == sorted(b["id"] for b in done)
    assert worst_off_plane(block) <= PLANARITY_TOLERANCE
    origin = np.array([*manifest["origin"], 0.0])
    for entry in done:
        alone = json.loads((out / f"buildings/{entry['id']}.city.json").read_text())
        jsonschema.validate(alone, SCHEMA)
        assert alone["metadata"]["referenceSystem"] == block["metadata"]["referenceSystem"]
        # The block holds each building's file, vertex for vertex.
        np.testing.assert_allclose(object_vertices(block, entry["id"]), object_vertices(alone, entry["id"]),
                                   atol=1e-6)
        assert block["CityObjects"][entry["id"]]["attributes"] == alone["CityObjects"][entry["id"]]["attributes"]
        # In the CRS: over the building's cloud (block frame) plus the block origin.
        cloud, _ = read_ply(out / entry["ply"])
        placed = object_vertices(alone, entry["id"])
        np.testing.assert_allclose(placed[:, :2].min(0), cloud[:, :2].min(0) + origin[:2], atol=1.0)
        np.testing.assert_allclose(placed[:, :2].max(0), cloud[:, :2].max(0) + origin[:2], atol=1.0)
        attributes = alone["CityObjects"][entry["id"]]["attributes"]
        assert attributes["aim2pc_eave_height"] == pytest.approx(entry["eave_height"], abs=5e-4)  # millimetres
        assert attributes["aim2pc_top_height"] == pytest.approx(entry["top_height"], abs=5e-4)
        assert attributes["aim2pc_height_source"] == "attributes"  # make_block's footprints carry their heights


def run_cjio(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", "from cjio.cjio import cli; cli()", *map(str, args)],
                          capture_output=True, text=True, timeout=120)


def test_the_block_cityjson_round_trips_through_cjio(block_run, tmp_path):
    out, _ = block_run
    block = json.loads((out / "block.city.json").read_text())
    saved = tmp_path / "saved.city.json"
    done = run_cjio(out / "block.city.json", "info", "save", saved)
    assert done.returncode == 0, done.stderr
    assert "32633" in done.stdout and "Building" in done.stdout, done.stdout  # its CRS and city objects
    again = json.loads(saved.read_text())
    jsonschema.validate(again, SCHEMA)
    assert again["metadata"]["referenceSystem"] == block["metadata"]["referenceSystem"]
    assert again["CityObjects"] == block["CityObjects"]
    np.testing.assert_allclose(cityjson_vertices(again), cityjson_vertices(block), atol=1e-6)


def test_an_off_plane_face_is_written_as_its_triangles():
    solid = gable_solid()
    roof = next(k for k, surface in enumerate(solid.surfaces) if surface.kind == 2)
    corner = solid.surfaces[roof].rings[0][0]
    vertices = solid.vertices.copy()
    vertices[corner, 2] += 0.2  # 20 cm up: the roof faces meeting there are no longer planar, the mesh still closed
    from dataclasses import replace

    bent = replace(solid, vertices=vertices)
    document = city_json({"bent": bent})
    jsonschema.validate(document, SCHEMA)
    assert worst_off_plane(document) <= PLANARITY_TOLERANCE
    attributes = document["CityObjects"]["bent"]["attributes"]
    assert attributes["aim2pc_triangulated_faces"] >= 1
    shell = document["CityObjects"]["bent"]["geometry"][0]["boundaries"][0]
    assert len(shell) > len(solid.surfaces)
    # The shell is still closed: every edge of its polygons is used once each way.
    edges = [(ring[k], ring[(k + 1) % len(ring)]) for surface in shell for ring in surface for k in range(len(ring))]
    assert sorted(edges) == sorted((b, a) for a, b in edges) and len(set(edges)) == len(edges)


def test_reconstruct_cityjson_of_a_geotiff_is_in_its_crs(house):
    folder, result = house
    document = json.loads((folder / "house.city.json").read_text())
    jsonschema.validate(document, SCHEMA)
    assert document["metadata"]["referenceSystem"] == "https://www.opengis.net/def/crs/EPSG/0/32616"
    rows, cols = np.nonzero(result.mask)
    placed = object_vertices(document, "house")
    # The footprint where the image's transform puts the mask's pixels (within two pixels of simplification).
    expected_low = [HOUSE_CORNER[0] + cols.min() * HOUSE_GSD, HOUSE_CORNER[1] - (rows.max() + 1) * HOUSE_GSD]
    expected_high = [HOUSE_CORNER[0] + (cols.max() + 1) * HOUSE_GSD, HOUSE_CORNER[1] - rows.min() * HOUSE_GSD]
    np.testing.assert_allclose(placed[:, :2].min(0), expected_low, atol=2 * HOUSE_GSD)
    np.testing.assert_allclose(placed[:, :2].max(0), expected_high, atol=2 * HOUSE_GSD)
    attributes = document["CityObjects"]["house"]["attributes"]
    assert attributes["aim2pc_top_height"] == pytest.approx(result.settings["top_height"], abs=5e-4)
    assert attributes["aim2pc_height_source"] == result.settings["height_source"]


def test_the_las_crs_is_wkt1(block_run):
    import laspy
    from laspy.vlrs.known import WktCoordinateSystemVlr

    out, _ = block_run
    las = laspy.read(out / "block.las")
    (wkt,) = [vlr.string for vlr in las.header.vlrs if isinstance(vlr, WktCoordinateSystemVlr)]
    assert wkt.startswith("PROJCS[") and "PROJCRS[" not in wkt  # WKT1, not WKT2
    assert las.header.global_encoding.wkt
    assert las.header.parse_crs().to_epsg() == 32633


BLENDER_IMPORT = textwrap.dedent("""
    import json, os, sys
    import bpy
    from mathutils import Vector

    report = {}
    for path in sys.argv[1:]:
        bpy.ops.wm.read_factory_settings(use_empty=True)
        if path.endswith(".glb"):
            bpy.ops.import_scene.gltf(filepath=path)
        elif path.endswith(".obj"):
            bpy.ops.wm.obj_import(filepath=path)
        else:
            bpy.ops.wm.ply_import(filepath=path)
        corners = [obj.matrix_world @ v.co for obj in bpy.context.scene.objects if obj.type == "MESH"
                   for v in obj.data.vertices]
        report[path] = [[min(c[k] for c in corners) for k in range(3)], [max(c[k] for c in corners) for k in range(3)]]
    print("REPORT" + json.dumps(report), flush=True)
    # The bpy 4.2.0 module segfaults at interpreter exit once its glTF add-on has run (even exporting the
    # default cube); the report is complete by then, so leave without the interpreter's teardown.
    os._exit(0)
""")


def blender_bounds(paths) -> dict:
    done = subprocess.run([sys.executable, "-c", BLENDER_IMPORT, *map(str, paths)], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    report = json.loads(done.stdout.split("REPORT", 1)[1])
    return {Path(path).name if Path(path).parent.name != "buildings" else f"buildings/{Path(path).name}":
            np.array(bounds) for path, bounds in report.items()}


@pytest.mark.blender
@pytest.mark.slow
def test_every_export_stands_upright_in_blender_over_its_cloud(house, block_run):
    folder, result = house
    out, manifest = block_run
    done = [b for b in manifest["buildings"] if b["status"] == "done"]
    bounds = blender_bounds([folder / name for name in ("cloud.ply", "house.glb", "house.obj", "house.ply")]
                            + [out / "block.ply", out / "block.glb", out / "block.obj"]
                            + [out / f"buildings/{b['id']}.{suffix}" for b in done for suffix in ("ply", "glb", "obj")])
    pairs = [("cloud.ply", name, 0.5) for name in ("house.glb", "house.obj", "house.ply")]
    pairs += [("block.ply", name, 1.0) for name in ("block.glb", "block.obj")]
    pairs += [(f"buildings/{b['id']}.ply", f"buildings/{b['id']}.{suffix}", 1.0) for b in done for suffix in ("glb", "obj")]
    for cloud, solid, tolerance in pairs:
        low, high = bounds[solid]
        # Upright: standing on the ground along Blender's z, as tall as the cloud...
        assert low[2] == pytest.approx(0.0, abs=1e-4), solid
        assert high[2] == pytest.approx(bounds[cloud][1][2], rel=0.1), solid
        # ...and over the cloud's footprint.
        np.testing.assert_allclose(low[:2], bounds[cloud][0][:2], atol=tolerance, err_msg=solid)
        np.testing.assert_allclose(high[:2], bounds[cloud][1][:2], atol=tolerance, err_msg=solid)


def test_batch_prints_each_buildings_solid_warnings(block_run, capsys):
    from engine.cli.batch import print_warnings

    out, manifest = block_run
    print_warnings(manifest)
    block = json.loads((out / "block.city.json").read_text())
    expected = [f"warning: building {name}: {warning}" for name, city_object in block["CityObjects"].items()
                for warning in city_object["attributes"]["aim2pc_warnings"]]
    assert sorted(capsys.readouterr().err.splitlines()) == sorted(expected)
