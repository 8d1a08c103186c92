"""City blocks through ``python -m engine batch``: real GeoTIFFs, world files, GeoJSON, the default model."""
import hashlib
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading

import cv2
import numpy as np
import pytest

from helpers import REPO, run_engine_cli
from bench.robustness.kill_resume import (FinishedFirst, batch_command, building_written, compare,
                                          kill_and_resume)
from engine.batch import Settings, run_batch
from engine.errors import EngineError
from engine.core.files import read_ply
from engine.lod2.export import Y_UP
from engine.errors import Cancelled

sys.path.insert(0, str(REPO / "examples"))
from make_block import CRS, GSD, ORIGIN, make_block  # noqa: E402

POINTS = 1000


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    return make_block(tmp_path_factory.mktemp("block"), count=6, world_file=True)


@pytest.fixture(scope="module")
def tif_run(block, tmp_path_factory):
    out = tmp_path_factory.mktemp("tif_run")
    done = run_engine_cli("batch", "--image", block["tif"], "--footprints", block["geojson"], "--out", out,
                          "--points", POINTS, "--workers", 2, "--batch-size", 4, "--quiet")
    assert done.returncode == 0, done.stderr
    return out, json.loads((out / "manifest.json").read_text())


def silhouette_centroid(points: np.ndarray, cell: float = 0.2) -> np.ndarray:
    """The area centroid of the cloud's top view (independent of how densely each part is sampled)."""
    low = points[:, :2].min(axis=0)
    cells = ((points[:, :2] - low) / cell).astype(int)
    grid = np.zeros(cells.max(axis=0) + 1, np.uint8)
    grid[cells[:, 0], cells[:, 1]] = 1
    grid = cv2.morphologyEx(grid, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
    return low + (np.column_stack(np.nonzero(grid)).mean(axis=0) + 0.5) * cell


@pytest.mark.slow
def test_buildings_stand_on_their_footprints_at_the_heights_of_their_attributes(block, tif_run):
    from shapely.geometry import Polygon

    out, manifest = tif_run
    assert manifest["crs"] == CRS and manifest["gsd"] == pytest.approx(GSD)
    assert (manifest["done"], manifest["skipped"], manifest["failed"]) == (6, 0, 0)
    origin = np.array(manifest["origin"])
    houses = {house["id"]: house for house in block["houses"]}
    for entry in manifest["buildings"]:
        house = houses[entry["id"]]
        true_centroid = np.array(Polygon(house["outline"]).centroid.coords[0])
        assert np.abs(np.array(entry["centroid"]) - true_centroid).max() < 0.05  # the reprojected footprint
        points, extra = read_ply(out / entry["ply"])
        assert points.shape == (POINTS, 3)
        assert np.abs(silhouette_centroid(points) + origin - true_centroid).max() < 0.5
        attributes = house["attributes"]
        if "height" in attributes:
            assert points[:, 2].max() == pytest.approx(attributes["height"], rel=0.02)
            assert entry["eave_height"] == pytest.approx(attributes["height"] - attributes["roof:height"])
        if "building:levels" in attributes:
            assert entry["eave_height"] == pytest.approx(3.0 * attributes["building:levels"])
        assert 3.0 < entry["top_height"] < 20.0
    merged, extra = read_ply(out / "block.ply")
    assert len(merged) == 6 * POINTS and sorted(set(extra["building"].tolist())) == list(range(6))
    import laspy

    las = laspy.read(out / "block.las")
    assert las.header.parse_crs().to_epsg() == 32633
    np.testing.assert_allclose(las.x, merged[:, 0] + origin[0], atol=2e-3)
    np.testing.assert_array_equal(np.asarray(las.building), extra["building"])


@pytest.mark.slow
def test_a_png_with_a_world_file_gives_what_the_geotiff_gives(block, tif_run, tmp_path):
    out, manifest = tif_run
    png = run_batch(block["png"], block["geojson"], tmp_path, settings=Settings(points=POINTS, batch_size=4),
                    workers=1)
    assert png["origin"] == manifest["origin"] and png["crs"] == manifest["crs"]
    for ours, theirs in zip(png["buildings"], manifest["buildings"]):
        assert ours["centroid"] == pytest.approx(theirs["centroid"])
        np.testing.assert_allclose(read_ply(tmp_path / ours["ply"])[0], read_ply(out / theirs["ply"])[0], atol=1e-4)


def write_geojson(path, features, crs=None):
    document = {"type": "FeatureCollection", "features": [
        {"type": "Feature", "id": name, "properties": {}, "geometry": geometry} for name, geometry in features]}
    if crs:
        document["crs"] = {"type": "name", "properties": {"name": crs}}
    path.write_text(json.dumps(document))
    return path


def square(x, y, size):
    return [[x, y], [x + size, y], [x + size, y + size], [x, y + size], [x, y]]


def test_each_bad_footprint_is_recorded_and_the_run_goes_on(block, tmp_path):
    x0, y0 = ORIGIN[0] + 6, ORIGIN[1] - 16  # inside the first house's cell, in the image's CRS
    courtyard = {"type": "Polygon", "coordinates": [square(x0, y0, 10), square(x0 + 3.5, y0 + 3.5, 3)]}
    features = [
        ("good", {"type": "Polygon", "coordinates": [square(x0 + 22, y0, 9)]}),
        ("bowtie", {"type": "Polygon", "coordinates": [[[x0 + 44, y0], [x0 + 52, y0 + 8], [x0 + 52, y0],
                                                        [x0 + 44, y0 + 8], [x0 + 44, y0]]]}),
        ("edge", {"type": "Polygon", "coordinates": [square(ORIGIN[0] - 4, y0, 9)]}),
        ("away", {"type": "Polygon", "coordinates": [square(ORIGIN[0] - 500, y0, 9)]}),
        ("tiny", {"type": "Polygon", "coordinates": [square(x0 + 22, y0 - 20, 0.5)]}),
        ("two", {"type": "MultiPolygon", "coordinates": [[square(x0 + 44, y0 - 20, 9)], [square(x0 + 60, y0 - 20, 2)]]}),
        ("yard", courtyard),
        ("point", {"type": "Point", "coordinates": [x0, y0]}),
    ]
    path = write_geojson(tmp_path / "bad.geojson", features, crs="urn:ogc:def:crs:EPSG::32633")
    manifest = run_batch(block["tif"], path, tmp_path / "out", settings=Settings(points=POINTS), workers=1)
    entries = {entry["id"]: entry for entry in manifest["buildings"]}
    assert entries["good"]["status"] == "done" and entries["good"]["reason"] is None
    assert entries["bowtie"]["status"] == "done" and "make_valid" in entries["bowtie"]["reason"]
    assert entries["edge"]["status"] == "done" and any("image edge" in w for w in entries["edge"]["warnings"])
    assert entries["away"]["status"] == "skipped" and entries["away"]["reason"] == "outside the image"
    assert entries["tiny"]["status"] == "skipped" and "too small" in entries["tiny"]["reason"]
    assert entries["two"]["status"] == "done" and "largest of its 2 parts" in entries["two"]["reason"]
    assert entries["yard"]["status"] == "done" and "courtyard" in entries["yard"]["reason"]
    assert entries["point"]["status"] == "failed" and "Point" in entries["point"]["reason"]
    assert (manifest["done"], manifest["skipped"], manifest["failed"]) == (5, 2, 1)
    # The courtyard stays open: no roof over it.
    yard, _ = read_ply(tmp_path / "out" / entries["yard"]["ply"])
    local = yard[:, :2] + np.array(manifest["origin"]) - np.array([x0, y0])
    over_yard = np.all((local > 4.0) & (local < 6.0), axis=1)
    assert over_yard.sum() < 0.002 * len(yard)
    assert np.ptp(read_ply(tmp_path / "out" / entries["two"]["ply"])[0][:, 0]) < 10.5  # the 9 m part only


def test_inputs_that_make_the_run_impossible_exit_2_with_one_line_and_write_nothing(block, tmp_path, capsys):
    from engine.cli import main

    bare = tmp_path / "bare.png"
    shutil.copy(block["png"], bare)
    elsewhere = write_geojson(tmp_path / "elsewhere.geojson", [("far", {"type": "Polygon",
                                                                        "coordinates": [square(2.0, 40.0, 0.001)]})])
    unknown = write_geojson(tmp_path / "unknown.geojson", [("a", {"type": "Polygon",
                                                                   "coordinates": [square(0, 0, 1)]})],
                            crs="EPSG:999999")
    cases = {"no georeference": (bare, block["geojson"], "no georeference"),
             "unknown CRS": (block["tif"], unknown, "unknown CRS"),
             "nothing intersects": (block["tif"], elsewhere, "no footprint")}
    for name, (image, footprints, words) in cases.items():
        out = tmp_path / name.replace(" ", "_")
        code = main(["batch", "--image", str(image), "--footprints", str(footprints), "--out", str(out), "--quiet"])
        lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
        assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (name, lines)
        assert words in lines[0], (name, lines[0])
        assert not out.exists(), name


def test_batch_help_names_the_margin_and_the_height_options(capsys):
    from engine.cli import main

    with pytest.raises(SystemExit) as exit:
        main(["batch", "--help"])
    shown = " ".join(capsys.readouterr().out.split())
    assert exit.value.code == 0
    assert "(default: 5% of its larger side)" in shown and "--eave-height M" in shown and "--storeys" in shown


@pytest.mark.slow
def test_an_interrupted_run_resumes_without_redoing_finished_buildings(block, tmp_path):
    settings = Settings(points=POINTS, batch_size=2)
    cancel = threading.Event()

    def stop_after_first_batch(done, total):
        if done >= 2:
            cancel.set()

    with pytest.raises(Cancelled):
        run_batch(block["tif"], block["geojson"], tmp_path, settings=settings, workers=1,
                  progress=stop_after_first_batch, cancel=cancel)
    written = sorted(tmp_path.glob(".staging/buildings/*.ply"))  # staged until the run ends
    assert len(written) == 2 and not (tmp_path / "manifest.json").exists() and not (tmp_path / "buildings").exists()
    stamps = {path.name: path.stat().st_mtime_ns for path in written}
    manifest = run_batch(block["tif"], block["geojson"], tmp_path, settings=settings, workers=1)
    assert (manifest["done"], manifest["resumed"]) == (6, 2)
    assert {path.name: (tmp_path / "buildings" / path.name).stat().st_mtime_ns for path in written} == stamps
    assert not (tmp_path / ".staging").exists()
    # Other settings are other results: nothing is taken from the earlier run.
    again = run_batch(block["tif"], block["geojson"], tmp_path, settings=Settings(points=POINTS + 8, batch_size=2),
                      workers=1)
    assert again["resumed"] == 0 and len(read_ply(tmp_path / again["buildings"][0]["ply"])[0]) == POINTS + 8


@pytest.mark.slow
def test_two_torchrun_processes_give_what_one_process_gives(block, tif_run, tmp_path):
    out, manifest = tif_run
    env = dict(os.environ, OMP_NUM_THREADS="1")
    done = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
                           "-m", "engine", "batch", "--image", block["tif"], "--footprints", block["geojson"],
                           "--out", str(tmp_path), "--points", str(POINTS), "--batch-size", "4", "--quiet"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-3000:]
    merged = json.loads((tmp_path / "manifest.json").read_text())
    assert [b["id"] for b in merged["buildings"]] == [b["id"] for b in manifest["buildings"]]
    assert merged["done"] == manifest["done"] == 6
    for ours, theirs in zip(merged["buildings"], manifest["buildings"]):
        np.testing.assert_allclose(read_ply(tmp_path / ours["ply"])[0], read_ply(out / theirs["ply"])[0], atol=1e-5)
    np.testing.assert_allclose(read_ply(tmp_path / "block.ply")[0], read_ply(out / "block.ply")[0], atol=1e-5)


def test_rgb8_rule_for_16_bit_single_band_and_four_band_images():
    from engine.core.imaging import to_rgb8

    ramp = np.linspace(1000, 5000, 100 * 50).reshape(1, 100, 50).astype(np.uint16)
    grey = to_rgb8(ramp)
    assert grey.dtype == np.uint8 and grey.shape == (100, 50, 3)
    assert np.all(grey[..., 0] == grey[..., 2]) and grey.min() == 0 and grey.max() == 255
    rgba = np.stack([np.full((4, 4), v, np.uint8) for v in (10, 20, 30, 255)])
    assert to_rgb8(rgba)[0, 0].tolist() == [10, 20, 30]
    with pytest.raises(EngineError, match="bands"):
        to_rgb8(np.zeros((5, 4, 4), np.uint8))


def test_mesh_writes_each_buildings_solid_where_its_cloud_stands_and_one_block_glb(block, tmp_path):
    import trimesh

    out = tmp_path / "meshed"
    run_batch(block["tif"], block["geojson"], out, settings=Settings(points=POINTS, mesh=True), workers=1,
              limit=3)
    manifest = json.loads((out / "manifest.json").read_text())
    done = [entry for entry in manifest["buildings"] if entry["status"] == "done"]
    assert len(done) == 3
    nodes = 0
    for entry in done:
        solid = trimesh.load(out / f"buildings/{entry['id']}.glb", force="mesh")  # a node per surface kind
        solid.merge_vertices(merge_tex=True, merge_norm=True)
        solid.vertices = solid.vertices @ Y_UP  # glTF's +Y up back to the block frame's z up
        assert solid.is_watertight and solid.volume > 0
        cloud, _ = read_ply(out / entry["ply"])
        # The solid stands where the cloud stands, in the same block frame and metres.
        np.testing.assert_allclose(solid.bounds[:, :2], [cloud[:, :2].min(0), cloud[:, :2].max(0)], atol=1.0)
        assert solid.bounds[0, 2] == pytest.approx(0.0, abs=1e-6)
        assert solid.bounds[1, 2] == pytest.approx(entry["top_height"], rel=0.05)
        nodes += len(trimesh.load(out / f"buildings/{entry['id']}.glb", force="scene").geometry)
    assert len(trimesh.load(out / "block.glb", force="scene").geometry) == nodes


def checksums(folder):
    """Every file under folder (relative path -> sha256), the staging folder's aside."""
    return {str(path.relative_to(folder)): hashlib.sha256(path.read_bytes()).hexdigest()
            for path in sorted(folder.rglob("*")) if path.is_file() and ".staging" not in path.parts}


CLI_FIELDS = {"height": "height", "min_height": "min_height", "roof_height": "roof:height",
              "levels": "building:levels"}  # the batch command's --*-field defaults, in a run's settings


@pytest.fixture
def earlier_run(tif_run, tmp_path):
    """A copy of a finished 6-building run (points POINTS, batches of 4) to run over."""
    out = tmp_path / "earlier"
    shutil.copytree(tif_run[0], out)
    return out


@pytest.mark.slow
def test_a_run_that_loses_buildings_to_errors_leaves_the_earlier_run_byte_identical(block, earlier_run):
    before = checksums(earlier_run)
    # Every building fails: nothing is written, with one line, exit 2 (it exited 0 over an emptied block).
    done = run_engine_cli("batch", "--image", block["tif"], "--footprints", block["geojson"], "--out", earlier_run,
                          "--points", POINTS, "--eave-height", -3, "--quiet")
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    assert done.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert checksums(earlier_run) == before
    # Half of them fail (read as starting at their height attribute, they start above a 4 m eave): the
    # earlier 6 are kept.
    settings = Settings(points=16, batch_size=4, eave_height=4.0, fields={**CLI_FIELDS, "min_height": "height"})
    with pytest.raises(EngineError, match=r"kept the earlier run .* \(6 buildings done\): this run did 3 and 3 "
                                          r"failed \(first: H0000: the eave"):
        run_batch(block["tif"], block["geojson"], earlier_run, settings=settings, workers=1)
    assert checksums(earlier_run) == before
    # Without the earlier manifest the run commits, resuming its staged buildings; the failed ones' files go.
    (earlier_run / "manifest.json").unlink()
    manifest = run_batch(block["tif"], block["geojson"], earlier_run, settings=settings, workers=1)
    assert (manifest["done"], manifest["failed"], manifest["resumed"]) == (3, 3, 3)
    assert sorted(path.name for path in (earlier_run / "buildings").iterdir()) == [
        f"H000{number}.{kind}" for number in (1, 3, 5) for kind in ("json", "ply")]
    assert not (earlier_run / ".staging").exists()


def test_an_output_folder_that_cannot_be_written_is_one_line_before_any_work(block, tmp_path, capsys):
    """Root ignores permission bits: the folders are made unwritable by a regular file in the way and, where
    chattr works (ext4 and root's CAP_LINUX_IMMUTABLE), the immutable attribute."""
    from engine.cli import main

    in_the_way = tmp_path / "a_file"
    in_the_way.write_text("")
    cases = {"a file in the way": in_the_way / "out", "a regular file": in_the_way}
    immutable = tmp_path / "immutable"
    immutable.mkdir()
    if subprocess.run(["chattr", "+i", str(immutable)], capture_output=True).returncode == 0:
        cases["immutable"] = immutable / "out"
    try:
        for name, out in cases.items():
            started = []
            with pytest.raises(EngineError, match=re.escape(f"cannot write the output folder {out}")) as refused:
                run_batch(block["tif"], block["geojson"], out, settings=Settings(points=POINTS),
                          progress=lambda done, total: started.append(done))
            assert not started, name  # refused before the first building
            assert ("is a file, not a folder" in str(refused.value)) == (name != "immutable"), str(refused.value)
            code = main(["batch", "--image", block["tif"], "--footprints", block["geojson"], "--out", str(out),
                         "--quiet"])
            lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
            assert code == 2 and len(lines) == 1 and lines[0].startswith("error: cannot write"), (name, lines)
        assert sorted(path.name for path in tmp_path.iterdir()) == ["a_file", "immutable"]
        assert in_the_way.read_text() == "" and not any(immutable.iterdir())
    finally:
        subprocess.run(["chattr", "-i", str(immutable)], capture_output=True)


@pytest.mark.slow
def test_a_truncated_building_is_redone_and_a_shorter_run_leaves_the_other_buildings(block, tif_run, earlier_run,
                                                                                     tmp_path):
    settings = Settings(points=POINTS, batch_size=4, fields=CLI_FIELDS)  # tif_run's
    ply = earlier_run / "buildings/H0005.ply"
    ply.write_bytes(ply.read_bytes()[:2000])
    manifest = run_batch(block["tif"], block["geojson"], earlier_run, settings=settings, workers=1)
    assert (manifest["done"], manifest["resumed"]) == (6, 5)
    np.testing.assert_allclose(read_ply(ply)[0], read_ply(tif_run[0] / "buildings/H0005.ply")[0], atol=1e-4)
    # --limit 4: a block of the first 4, whose origin and neighbours are not the 6's: all 4 redone, as a fresh
    # run of 4 makes them; the other buildings' files stay (a subset never prunes).
    manifest = run_batch(block["tif"], block["geojson"], earlier_run, settings=settings, workers=1, limit=4)
    assert (manifest["done"], manifest["resumed"], len(manifest["buildings"])) == (4, 0, 4)
    fresh = run_batch(block["tif"], block["geojson"], tmp_path / "fresh", settings=settings, workers=1, limit=4)
    for ours, theirs in zip(manifest["buildings"], fresh["buildings"]):
        assert (earlier_run / ours["ply"]).read_bytes() == (tmp_path / "fresh" / theirs["ply"]).read_bytes()
    assert sorted(path.name for path in (earlier_run / "buildings").iterdir()) == [
        f"H000{number}.{kind}" for number in range(6) for kind in ("json", "ply")]
    assert sorted(path.name for path in earlier_run.iterdir()) == ["block.las", "block.ply", "buildings",
                                                                    "manifest.json", "orthophoto.png"]


@pytest.mark.slow
@pytest.mark.bench
def test_a_run_killed_twice_then_resumed_equals_an_uninterrupted_one(tmp_path):
    """SIGKILL to the run's process once a building is staged, then SIGINT to its process group (Ctrl-C) once
    another is, each while a batch is not even begun (so the run cannot end before the signal, whatever the
    load); bench/robustness/kill_resume.py does this 20 times at random moments. A run that still ends first
    (its folder whole: nothing left to kill) is tried again on a block twice as large, then fails, saying so."""
    options = (200, 2, 2)  # points, workers, batch size
    in_hand = options[1] * options[2]  # buildings the workers may be reconstructing at once
    failures = []
    for count in (12, 24):
        block = make_block(tmp_path / f"block{count}", count=count)
        reference, killed = tmp_path / f"reference{count}", tmp_path / f"killed{count}"
        assert subprocess.run(batch_command(block, reference, *options), cwd=REPO, timeout=600).returncode == 0

        def state(killed=killed, count=count):
            return building_written(killed, total=count, left=in_hand + 1)

        try:
            result = kill_and_resume(batch_command(block, killed, *options), killed,
                                     [("SIGKILL", state), ("SIGINT", state)])
            break
        except FinishedFirst as error:
            failures.append(f"{count} buildings: {error}")
    else:
        pytest.fail("no run could be killed in its state:\n" + "\n".join(failures))
    runs = result["runs"]
    assert [run["killed"] for run in runs] == [True, True] and not any(run["orphans"] for run in runs)
    assert runs[0]["returncode"] == -signal.SIGKILL and runs[1]["returncode"] == 130
    assert [line for line in runs[1]["stderr"].splitlines() if line.strip()] == ["interrupted"]
    assert result["half_written"] == []
    assert compare(reference, killed) == {"mismatches": {}, "leftovers": []}
