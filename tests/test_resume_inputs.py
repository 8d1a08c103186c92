"""Resume knows what each building was made from (issue 39): a footprint moved, its attributes changed or its
pixels changed redoes that building only, and the run says how many were redone and why; the old result is not
kept, and the untouched buildings' files keep their bytes and modification times. What the block gives a building
(its origin, its neighbours' heights) and the surface model's cells it read count too: the result is a fresh
run's."""
import json
import shutil
import sys

import numpy as np
import pytest

from helpers import REPO
from engine.batch import Settings, run_batch
from engine.geo.orthophoto import read_orthophoto, write_geotiff

sys.path.insert(0, str(REPO / "examples"))
from make_block import CRS, make_block  # noqa: E402

SETTINGS = Settings(points=300, batch_size=2)


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    return make_block(tmp_path_factory.mktemp("block"), count=4)


@pytest.fixture(scope="module")
def finished(block, tmp_path_factory):
    out = tmp_path_factory.mktemp("finished") / "out"
    run_batch(block["tif"], block["geojson"], out, settings=SETTINGS, workers=1)
    return out


def copy_of(finished, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(finished, out)  # copy2: the files keep their modification times
    return out


def files_of(out, building_id):
    """(bytes, mtime_ns) of each of a building's files."""
    return {path.name: (path.read_bytes(), path.stat().st_mtime_ns)
            for path in sorted((out / "buildings").glob(f"{building_id}.*"))}


def write_footprints(path, block, moved=None, attributes=None):
    """The block's footprints as GeoJSON (WGS 84, as make_block writes them), ``moved``: {id: (dx, dy) metres},
    ``attributes``: {id: properties}."""
    from pyproj import Transformer

    to_wgs84 = Transformer.from_crs(CRS, "EPSG:4326", always_xy=True)
    features = []
    for house in block["houses"]:
        outline = house["outline"] + np.asarray((moved or {}).get(house["id"], (0.0, 0.0)))
        lon, lat = to_wgs84.transform(outline[:, 0], outline[:, 1])
        ring = [[float(a), float(b)] for a, b in zip(lon, lat)]
        features.append({"type": "Feature", "id": house["id"],
                         "properties": (attributes or {}).get(house["id"], house["attributes"]),
                         "geometry": {"type": "Polygon", "coordinates": [ring + ring[:1]]}})
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return path


def test_an_unchanged_rerun_resumes_every_building(block, finished, tmp_path):
    out = copy_of(finished, tmp_path)
    before = {house["id"]: files_of(out, house["id"]) for house in block["houses"]}
    manifest = run_batch(block["tif"], block["geojson"], out, settings=SETTINGS, workers=1)
    assert manifest["resumed"] == 4 and manifest["redone"] == {}
    assert {house["id"]: files_of(out, house["id"]) for house in block["houses"]} == before


def as_fresh(block, footprints, out, tmp_path, settings=SETTINGS, **options):
    """Whether OUT's buildings (their manifest entries and files) are a fresh run's into an empty folder."""
    fresh = tmp_path / "fresh"
    made = run_batch(block["tif"], footprints, fresh, settings=settings, workers=1, **options)
    kept = json.loads((out / "manifest.json").read_text())
    assert kept["buildings"] == made["buildings"] and kept["origin"] == made["origin"]
    for entry in made["buildings"]:
        for name in entry["files"]:
            assert (out / name).read_bytes() == (fresh / name).read_bytes(), name
    return True


def test_a_moved_footprint_and_changed_attributes_redo_those_buildings_only(block, finished, tmp_path):
    out = copy_of(finished, tmp_path)
    old = json.loads((out / "manifest.json").read_text())["buildings"]
    assert "height" not in block["houses"][3]["attributes"]  # its heights its neighbours': H0000's among them
    # H0000 moved inside the block's bounds (its origin kept); H0003 given a height: its fallback no longer counts
    changed = write_footprints(tmp_path / "changed.geojson", block, moved={"H0000": (3.0, 0.0)},
                               attributes={"H0003": {**block["houses"][3]["attributes"], "height": 40}})
    untouched = {building_id: files_of(out, building_id) for building_id in ("H0001", "H0002")}
    old_ply = {building_id: (out / f"buildings/{building_id}.ply").read_bytes() for building_id in ("H0000", "H0003")}
    manifest = run_batch(block["tif"], changed, out, settings=SETTINGS, workers=1)
    assert manifest["redone"] == {"footprint moved": 1, "attributes changed": 1} and manifest["resumed"] == 2
    assert json.loads((out / "manifest.json").read_text())["redone"] == manifest["redone"]
    new = {entry["id"]: entry for entry in manifest["buildings"]}
    # The old results are not kept: H0000 sits 3 m east, H0003 is 40 m tall.
    assert new["H0000"]["centroid"][0] == pytest.approx(old[0]["centroid"][0] + 3.0, abs=0.5)
    assert old[3]["top_height"] != pytest.approx(40) and new["H0003"]["top_height"] == pytest.approx(40)
    for building_id, ply in old_ply.items():
        assert (out / f"buildings/{building_id}.ply").read_bytes() != ply
    assert {building_id: files_of(out, building_id) for building_id in ("H0001", "H0002")} == untouched
    record = json.loads((out / "buildings/H0000.json").read_text())
    assert record["inputs"]["footprint"] != json.loads((finished / "buildings/H0000.json").read_text())[
        "inputs"]["footprint"]
    assert as_fresh(block, changed, out, tmp_path)


def test_a_footprint_moved_at_the_blocks_edge_moves_its_origin_and_every_building_is_redone(block, finished,
                                                                                            tmp_path):
    """The block's origin is the centre of the footprints' bounds, whole metres, and every building's PLY is
    relative to it: H0000, the northernmost, moved 14 m south moves it 1 m, and a building kept would sit 1 m
    off in block.ply (its record's footprint, attributes and pixels unchanged)."""
    out = copy_of(finished, tmp_path)
    changed = write_footprints(tmp_path / "changed.geojson", block, moved={"H0000": (0.0, -14.0)})
    manifest = run_batch(block["tif"], changed, out, settings=SETTINGS, workers=1)
    assert manifest["origin"] != json.loads((finished / "manifest.json").read_text())["origin"]
    block_changed = "the block changed (its origin, sun, view or neighbours)"
    assert manifest["redone"] == {"footprint moved": 1, block_changed: 3}
    assert manifest["resumed"] == 0 and as_fresh(block, changed, out, tmp_path)


def test_a_neighbours_changed_height_redoes_the_building_whose_fallback_it_gave(block, finished, tmp_path):
    """H0003 has no height of its own: its fallback is its known neighbours', so H0002 at 40 m changes it."""
    out = copy_of(finished, tmp_path)
    old = json.loads((out / "manifest.json").read_text())["buildings"][3]
    assert old["height_source"] == "neighbours"
    changed = write_footprints(tmp_path / "changed.geojson", block,
                               attributes={"H0002": {**block["houses"][2]["attributes"], "height": 40}})
    manifest = run_batch(block["tif"], changed, out, settings=SETTINGS, workers=1)
    assert manifest["redone"] == {"attributes changed": 1,
                                  "the block changed (its origin, sun, view or neighbours)": 1}
    assert manifest["resumed"] == 2 and manifest["buildings"][3]["top_height"] != pytest.approx(old["top_height"])
    assert as_fresh(block, changed, out, tmp_path)


def test_a_surface_model_rewritten_with_its_size_and_time_kept_is_seen(block, tmp_path):
    """The surface model's file identity (path, size, modification time) does not see a model rewritten in
    place with its time put back (cp -p, rsync -t): each building's record keeps a digest of the cells it read."""
    import os
    from dataclasses import replace

    ndsm = tmp_path / "ndsm.tif"
    height, width = block["shape"]
    cells = (round(height * 0.1 / 0.25), round(width * 0.1 / 0.25))  # make_block's 0.1 m pixels, 0.25 m cells
    geo = (0.25, 0.0, 500000.0, 0.0, -0.25, 5540000.0)
    write_geotiff(ndsm, np.full(cells, 12.0, np.float32), geo, CRS)  # 12 and 20 m: files of one size
    settings = replace(SETTINGS, ndsm=str(ndsm))
    out = tmp_path / "out"
    run_batch(block["tif"], block["geojson"], out, settings=settings, workers=1)
    stat = ndsm.stat()
    write_geotiff(ndsm, np.full(cells, 20.0, np.float32), geo, CRS)
    os.utime(ndsm, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert ndsm.stat().st_size == stat.st_size  # the same file identity
    manifest = run_batch(block["tif"], block["geojson"], out, settings=settings, workers=1)
    assert manifest["redone"] == {"surface model changed": 4} and manifest["resumed"] == 0
    assert all(entry["top_height"] == pytest.approx(20.0) for entry in manifest["buildings"])
    assert as_fresh(block, block["geojson"], out, tmp_path, settings)


def test_a_blanked_building_in_the_image_redoes_that_building_only(block, finished, tmp_path):
    out = copy_of(finished, tmp_path)
    photo = read_orthophoto(block["tif"])
    rgb = photo.rgb.copy()
    outline = block["houses"][3]["outline"]  # the last house: the image's far corner
    cols, rows = photo.to_pixels(outline).T
    rgb[int(rows.min()):int(np.ceil(rows.max())), int(cols.min()):int(np.ceil(cols.max()))] = (70, 122, 78)  # lawn
    blanked = tmp_path / "blanked.tif"
    write_geotiff(blanked, rgb, photo.transform, CRS)
    untouched = {building_id: files_of(out, building_id) for building_id in ("H0000", "H0001", "H0002")}
    old_ply = (out / "buildings/H0003.ply").read_bytes()
    manifest = run_batch(blanked, block["geojson"], out, settings=SETTINGS, workers=1)
    assert manifest["redone"] == {"image changed": 1} and manifest["resumed"] == 3
    assert (out / "buildings/H0003.ply").read_bytes() != old_ply
    assert {building_id: files_of(out, building_id) for building_id in ("H0000", "H0001", "H0002")} == untouched
    assert json.loads((out / "buildings/H0003.json").read_text())["inputs"]["image"]["path"] == str(blanked.resolve())


def test_records_of_an_older_release_are_redone_and_said_so(block, tmp_path, capsys):
    from engine.cli import main

    out = tmp_path / "out"
    command = ["batch", "--image", block["tif"], "--footprints", block["geojson"], "--out", str(out), "--points",
               str(SETTINGS.points), "--batch-size", str(SETTINGS.batch_size), "--workers", "1"]
    assert main(command) == 0
    for building_id in ("H0000", "H0001"):  # as release 2 wrote them: no inputs
        path = out / f"buildings/{building_id}.json"
        record = json.loads(path.read_text())
        del record["inputs"]
        path.write_text(json.dumps({**record, "version": 2}))
    untouched = {building_id: files_of(out, building_id) for building_id in ("H0002", "H0003")}
    capsys.readouterr()
    assert main(command) == 0
    printed = capsys.readouterr().out
    assert "4 done (2 from an earlier run)" in printed and "2 redone: made by an older release (2)" in printed
    assert json.loads((out / "buildings/H0000.json").read_text())["version"] == 3
    assert {building_id: files_of(out, building_id) for building_id in ("H0002", "H0003")} == untouched


def test_changed_settings_redo_every_building_saying_why(block, finished, tmp_path):
    from dataclasses import replace

    out = copy_of(finished, tmp_path)
    manifest = run_batch(block["tif"], block["geojson"], out, settings=replace(SETTINGS, points=301), workers=1)
    assert manifest["redone"] == {"settings changed": 4} and manifest["resumed"] == 0


def test_a_record_made_over_another_surface_model_is_redone_as_such(finished):
    from dataclasses import replace

    from engine.batch.store import redo_reason

    record = json.loads((finished / "buildings/H0001.json").read_text())
    plan = {**record["batch"], "inputs": {"H0001": record["inputs"]}}
    assert redo_reason(record, SETTINGS, plan) is None
    other_model = replace(SETTINGS, surface_identity={"ndsm": {"path": "/data/ndsm.tif", "size": 1, "mtime_ns": 2}})
    assert redo_reason(record, other_model, plan) == "surface model changed"
    moved = {**plan, "inputs": {"H0001": {**record["inputs"], "footprint": "0" * 64, "pixels": "1" * 64}}}
    assert redo_reason(record, SETTINGS, moved) == "footprint moved"  # its pixels moved with it
    assert redo_reason(record, SETTINGS, {**plan, "seed": plan["seed"] + 1}) == "its batch changed"
    earlier = {**record, "inputs": {key: value for key, value in record["inputs"].items()
                                    if key not in ("surface", "block")}}  # version 3 before those two
    assert redo_reason(earlier, SETTINGS, plan) == "made by an older release"
