"""A block as an architect takes it: footprints cut by the image's edge kept and flagged (or left out with
--skip-edge), every footprint in the manifest in the file's order, ids found in the footprints (osm_id), the
solids as GLB, OBJ and PLY, and CityJSON with LoD 1.2 beside 2.2 and its quality attributes, as one document
(cjio) and as CityJSONSeq."""
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import trimesh
from pyproj import Transformer

from helpers import REPO
from engine.batch import Settings, run_batch
from engine.geo.orthophoto import read_orthophoto
from engine.lod2.cityjson import BLOCK_LOD, LOD, height_attributes
from engine.lod2.export import y_up

sys.path.insert(0, str(REPO / "examples"))
from make_block import CRS, ORIGIN, make_block  # noqa: E402

SCHEMA = json.loads((Path(__file__).parent / "data" / "cityjson_lod2_solid.schema.json").read_text())
EDGE_INSIDE_M = 3.0  # house 0 moved west until this much of it is left inside the image
OSM_IDS = [4101, 4102, 4103, 4104, 4105]


def edge_footprints(block: dict, folder: Path) -> Path:
    """make_block's footprints as an OSM export has them: no feature ids, an ``osm_id`` property; house 0
    moved west across the image's left edge (EDGE_INSIDE_M of it left inside), and a fifth footprint wholly
    west of the image (in the CRS, said by a ``crs`` member)."""
    to_crs = Transformer.from_crs("EPSG:4326", CRS, always_xy=True)
    features = []
    for number, feature in enumerate(json.loads(Path(block["geojson"]).read_text())["features"]):
        ring = np.array(to_crs.transform(*np.array(feature["geometry"]["coordinates"][0]).T)).T
        if number == 0:
            ring[:, 0] -= ring[:, 0].max() - EDGE_INSIDE_M - ORIGIN[0]
        features.append({"type": "Feature", "properties": {"osm_id": OSM_IDS[number], **feature["properties"]},
                         "geometry": {"type": "Polygon", "coordinates": [ring.tolist()]}})
    outside = np.array(features[1]["geometry"]["coordinates"][0]) - [200.0, 0.0]
    features.append({"type": "Feature", "properties": {"osm_id": OSM_IDS[4], "name": "far west"},
                     "geometry": {"type": "Polygon", "coordinates": [outside.tolist()]}})
    path = folder / "osm_export.geojson"
    path.write_text(json.dumps({"type": "FeatureCollection", "crs": {"type": "name", "properties": {"name": CRS}},
                                "features": features}))
    return path


@pytest.fixture(scope="module")
def edge_block(tmp_path_factory):
    folder = tmp_path_factory.mktemp("edge_block")
    block = make_block(folder, count=4)
    footprints = edge_footprints(block, folder)
    out = folder / "out"
    manifest = run_batch(block["tif"], footprints, out, workers=1, settings=Settings(
        points=500, mesh=True, mesh_formats="glb,obj,ply", cityjson=True))
    return block, footprints, out, manifest


def entry_of(manifest, building_id) -> dict:
    (entry,) = [entry for entry in manifest["buildings"] if entry["id"] == building_id]
    return entry


@pytest.mark.slow
def test_every_footprint_is_listed_in_the_files_order_and_the_ids_are_the_osm_ids(edge_block):
    _, _, _, manifest = edge_block
    assert (manifest["id_field"], manifest["id_from"]) == ("osm_id", "detected")
    assert [entry["id"] for entry in manifest["buildings"]] == [str(number) for number in OSM_IDS]
    assert [entry["status"] for entry in manifest["buildings"]] == ["done"] * 4 + ["skipped"]
    assert manifest["buildings"][-1]["reason"] == "outside the image"


@pytest.mark.slow
def test_a_footprint_the_edge_cuts_is_kept_flagged_and_reconstructed_inside(edge_block):
    block, _, out, manifest = edge_block
    cut = entry_of(manifest, "4101")
    assert [warning for warning in cut["warnings"] if "image edge" in warning], cut["warnings"]
    assert not any("image edge" in warning for entry in manifest["buildings"][1:] for warning in entry["warnings"])
    # Its solid is the part inside the image: from the image's left edge to the footprint's east side.
    left = read_orthophoto(block["tif"]).bounds[0] - manifest["origin"][0]
    solid = trimesh.load(out / "buildings/4101.solid.ply", process=False)
    assert solid.bounds[0, 0] == pytest.approx(left, abs=0.2)
    assert solid.bounds[1, 0] == pytest.approx(left + EDGE_INSIDE_M, abs=0.3)
    assert cut["centroid"][0] == pytest.approx(ORIGIN[0] + EDGE_INSIDE_M / 2, abs=0.3)  # the inside part's


BLOCK_SCENE = textwrap.dedent("""
    import json, os, sys
    import bpy
    from aim2pc_addon.block.operators import load_block
    from aim2pc_addon.block.scene import build_block

    out = sys.argv[1]
    manifest = json.load(open(os.path.join(out, "manifest.json")))
    clouds, solids = load_block(out, manifest, clouds=False, solids=True)
    built = build_block(bpy.context.scene, manifest, clouds, out, "SEPARATE", solids)
    print("REPORT" + json.dumps({obj.name: obj["aim2pc_warnings"] for obj in built["buildings"]}), flush=True)
    os._exit(0)  # the bpy module's teardown is no part of the test
""")


@pytest.mark.blender
@pytest.mark.slow
def test_the_edge_warning_reaches_the_buildings_blender_object(edge_block):
    _, _, out, _ = edge_block
    done = subprocess.run([sys.executable, "-c", BLOCK_SCENE, str(out)], capture_output=True, text=True, timeout=300,
                          cwd=REPO)
    assert done.returncode == 0, done.stderr[-2000:]
    warnings = json.loads(done.stdout.split("REPORT", 1)[1])
    assert sorted(warnings) == ["4101", "4102", "4103", "4104"]
    assert "image edge" in warnings["4101"]
    assert not any("image edge" in text for name, text in warnings.items() if name != "4101")


@pytest.mark.slow
def test_skip_edge_leaves_the_cut_footprint_out_with_its_reason(edge_block, tmp_path):
    block, footprints, _, _ = edge_block
    manifest = run_batch(block["tif"], footprints, tmp_path / "out", workers=1,
                         settings=Settings(points=500, skip_edge=True), limit=2)
    assert [(entry["id"], entry["status"]) for entry in manifest["buildings"]] == [("4101", "skipped"),
                                                                                   ("4102", "done")]
    reason = manifest["buildings"][0]["reason"]
    assert "image edge" in reason and "--skip-edge" in reason and "inside" in reason
    assert not (tmp_path / "out/buildings/4101.ply").exists()


@pytest.mark.slow
def test_the_batch_obj_stands_upright_as_its_glb_over_its_ply(edge_block):
    _, _, out, manifest = edge_block
    done = [entry for entry in manifest["buildings"] if entry["status"] == "done"]
    for stem in ["block", *(f"buildings/{entry['id']}" for entry in done)]:
        ply = trimesh.load(out / f"{stem}.solid.ply", process=False)  # z up, as the clouds
        upright = np.sort(y_up(ply.bounds), axis=0)
        for suffix in ("obj", "glb"):
            loaded = trimesh.load(out / f"{stem}.{suffix}", force="mesh", process=False)
            np.testing.assert_allclose(loaded.bounds, upright, atol=1e-5, err_msg=f"{stem}.{suffix}")
    obj = (out / "block.obj").read_text()
    assert [line.split()[1] for line in obj.splitlines() if line.startswith("o ")] == [e["id"] for e in done]
    assert (out / "block.mtl").is_file()
    tops = trimesh.load(out / "block.obj", force="mesh", process=False).bounds[1, 1]
    assert tops == pytest.approx(max(entry["top_height"] for entry in done), abs=1e-3)  # height along +Y
    files = set(entry_of(manifest, "4102")["files"])
    assert {f"buildings/4102.{suffix}" for suffix in ("glb", "obj", "mtl", "solid.ply", "solid.npz")} <= files


def area_vector(points: np.ndarray) -> np.ndarray:
    """A planar ring's area times its normal (counter-clockwise seen from the normal's side)."""
    return 0.5 * np.cross(points, np.roll(points, -1, axis=0)).sum(axis=0)


def shell_volume(vertices: np.ndarray, shell: list) -> float:
    """The signed volume a closed shell of planar polygons encloses (positive: its faces face outwards)."""
    return sum(vertices[ring][0] @ area_vector(vertices[ring]) / 3.0 for surface in shell for ring in surface)


def ground_area(vertices: np.ndarray, geometry: dict) -> float:
    """The area of a Solid's GroundSurface polygons (holes out), which face down."""
    kinds = [geometry["semantics"]["surfaces"][k]["type"] for k in geometry["semantics"]["values"][0]]
    return -sum(area_vector(vertices[ring])[2] for surface, kind in zip(geometry["boundaries"][0], kinds)
                if kind == "GroundSurface" for ring in surface)


@pytest.mark.slow
def test_the_cityjson_has_lod_1_2_beside_2_2_and_says_where_heights_came_from(edge_block):
    _, _, out, manifest = edge_block
    document = json.loads((out / "block.city.json").read_text())
    jsonschema.validate(document, SCHEMA)
    vertices = np.asarray(document["vertices"]) * document["transform"]["scale"] + document["transform"]["translate"]
    done = [entry for entry in manifest["buildings"] if entry["status"] == "done"]
    assert sorted(document["CityObjects"]) == sorted(entry["id"] for entry in done)
    sources = set()
    for entry in done:
        city_object = document["CityObjects"][entry["id"]]
        attributes = city_object["attributes"]
        assert attributes["aim2pc_height_source"] == entry["height_source"]
        assert attributes["aim2pc_default_heights"] == (entry["height_source"] == "default")
        sources.add(entry["height_source"])
        lod2, block = city_object["geometry"]
        assert (lod2["lod"], block["lod"]) == (LOD, BLOCK_LOD)
        inside = vertices[sorted({v for surface in lod2["boundaries"][0] for ring in surface for v in ring})]
        outer = vertices[sorted({v for surface in block["boundaries"][0] for ring in surface for v in ring})]
        # The block: on the LoD2 solid's footprint, from its base to its top (the record's), enclosing it.
        np.testing.assert_allclose(outer[:, :2].min(0), inside[:, :2].min(0), atol=1e-6)
        np.testing.assert_allclose(outer[:, :2].max(0), inside[:, :2].max(0), atol=1e-6)
        assert outer[:, 2].min() == pytest.approx(entry["base_height"], abs=5e-4)
        assert outer[:, 2].max() == pytest.approx(entry["top_height"], abs=5e-4)
        assert ground_area(vertices, block) == pytest.approx(ground_area(vertices, lod2), rel=1e-9)
        solid = trimesh.load(out / f"buildings/{entry['id']}.solid.ply", process=False)
        assert shell_volume(vertices, lod2["boundaries"][0]) == pytest.approx(solid.volume, rel=1e-3)
        assert shell_volume(vertices, block["boundaries"][0]) == pytest.approx(
            ground_area(vertices, lod2) * (entry["top_height"] - entry["base_height"]), rel=1e-3)
        assert shell_volume(vertices, block["boundaries"][0]) > solid.volume
    # the attributes' and a fallback (the known neighbours', here): the flag says default only for the default
    assert "attributes" in sources and sources & {"default", "neighbours"}, sources


def test_height_attributes_carry_the_sigmas_and_the_default_flag():
    read = {"base_height": 0.0, "eave_height": 5.2, "top_height": 8.9, "height_source": "image",
            "eave_sigma": 0.4, "top_sigma": 0.7, "base_altitude": None}
    attributes = height_attributes(read)
    assert (attributes["aim2pc_eave_sigma"], attributes["aim2pc_top_sigma"]) == (0.4, 0.7)
    assert attributes["aim2pc_default_heights"] is False and "aim2pc_base_altitude" not in attributes
    default = height_attributes({**read, "height_source": "default", "eave_sigma": None, "top_sigma": None})
    assert default["aim2pc_default_heights"] is True and "aim2pc_eave_sigma" not in default


def run_cjio(*args, stdin=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", "from cjio.cjio import cli; cli()", *map(str, args)],
                          capture_output=True, text=True, timeout=120, input=stdin)


@pytest.mark.slow
def test_cjio_reads_the_block_with_both_lods(edge_block, tmp_path):
    _, _, out, _ = edge_block
    document = json.loads((out / "block.city.json").read_text())
    for lod in (BLOCK_LOD, LOD):
        saved = tmp_path / f"lod{lod}.city.json"
        done = run_cjio(out / "block.city.json", "info", "lod_filter", lod, "save", saved)
        assert done.returncode == 0, done.stderr
        assert f"Building ({len(document['CityObjects'])})" in done.stdout, done.stdout
        kept = json.loads(saved.read_text())
        assert sorted(kept["CityObjects"]) == sorted(document["CityObjects"])
        assert {part["lod"] for city_object in kept["CityObjects"].values() for part in city_object["geometry"]} \
            == {lod}


@pytest.mark.slow
def test_the_block_as_cityjsonseq_is_a_feature_a_line_and_cjio_streams_it(edge_block, tmp_path):
    _, _, out, _ = edge_block
    document = json.loads((out / "block.city.json").read_text())
    lines = [json.loads(line) for line in (out / "block.city.jsonl").read_text().splitlines()]
    first, features = lines[0], lines[1:]
    assert first["type"] == "CityJSON" and first["CityObjects"] == {} and first["vertices"] == []
    assert first["transform"] == document["transform"] and first["metadata"] == document["metadata"]
    assert [feature["type"] for feature in features] == ["CityJSONFeature"] * len(document["CityObjects"])
    transform = first["transform"]
    for feature in features:
        (name,) = feature["CityObjects"]
        assert feature["id"] == name
        # As a document of its own (the first line's transform and its own vertices), it passes the schema
        # and is the block's building, vertex for vertex.
        alone = {**first, "CityObjects": feature["CityObjects"], "vertices": feature["vertices"]}
        jsonschema.validate(alone, SCHEMA)
        local = np.asarray(feature["vertices"]) * transform["scale"] + transform["translate"]
        block = np.asarray(document["vertices"]) * transform["scale"] + transform["translate"]
        for ours, theirs in zip(feature["CityObjects"][name]["geometry"], document["CityObjects"][name]["geometry"]):
            assert ours["lod"] == theirs["lod"] and ours["semantics"] == theirs["semantics"]
            np.testing.assert_allclose(local[np.concatenate([np.concatenate(s) for s in ours["boundaries"][0]])],
                                       block[np.concatenate([np.concatenate(s) for s in theirs["boundaries"][0]])])
    saved = tmp_path / "from_seq.city.json"
    done = run_cjio("stdin", "info", "save", saved, stdin=(out / "block.city.jsonl").read_text())
    assert done.returncode == 0, done.stderr
    again = json.loads(saved.read_text())
    assert sorted(again["CityObjects"]) == sorted(document["CityObjects"])
