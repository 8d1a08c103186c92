"""Bad input on every path, generated (hypothesis, bench/fuzz/cases.py): each case is refused in one clean
line (exit 2, at most three lines on stderr, no traceback) or gives a valid result (exit 0 and its outputs),
and a refused case leaves the earlier run its --out names byte-identical. A fixed seed and a few examples a
command keep it within CI's time; ``python -m bench.fuzz.run`` runs thousands."""
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from bench.fuzz import cases
from engine.cli import COMMANDS
from engine.errors import EngineError
from engine.geo.footprints import clean_polygon, read_footprints, read_geometry
from engine.geo.orthophoto import read_orthophoto
from engine.core.imaging import read_image
from helpers import EXAMPLE_IMAGE, REPO

FAST = settings(derandomize=True, max_examples=25, deadline=None, database=None,
                suppress_health_check=list(HealthCheck))


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def assert_clean(argv, earlier, outputs):
    outcome = cases.run_cli(argv, earlier, outputs)
    assert outcome.kind in ("refused", "valid"), (argv, outcome)
    assert not outcome.changed, (argv, outcome.changed)
    return outcome


@pytest.mark.parametrize("command", ["reconstruct", "batch", "segment"])
def test_generated_command_lines_are_refused_in_one_line_and_leave_the_earlier_run(command, root):
    """Cases the network never sees (each carries one value no check takes, besides what was drawn)."""
    @FAST
    @given(st.data())
    def check(data):
        outcome = assert_clean(*data.draw(cases.CASES[command](root / command, network=False)))
        assert outcome.kind == "refused"

    check()


@pytest.mark.slow
def test_generated_prepare_runs_are_refused_or_valid(root):
    @settings(FAST, max_examples=15)
    @given(st.data())
    def check(data):
        assert_clean(*data.draw(cases.prepare_case(root / "prepare")))

    check()


@FAST
@given(cases.geometry())
def test_every_geometry_is_read_or_given_its_own_reason(raw):
    geometry, problem = read_geometry(raw, None)
    assert (geometry is None) == (problem is not None)
    if geometry is not None:
        polygon, notes = clean_polygon(geometry)
        assert polygon is not None or notes


@FAST
@given(cases.geojson_text())
def test_every_geojson_document_is_read_or_refused_in_one_line(tmp_path_factory, text):
    path = tmp_path_factory.mktemp("geojson") / "footprints.geojson"
    path.write_bytes(text)
    try:
        footprints = read_footprints(path, cases.CRS)
    except EngineError as error:
        assert "\n" not in str(error)
        return
    for footprint in footprints:
        assert (footprint.geometry is None) == (footprint.problem is not None)


@FAST
@given(st.data())
def test_every_image_file_is_read_or_refused_in_one_line(tmp_path_factory, data):
    folder = tmp_path_factory.mktemp("image")
    for reader, path in ((read_image, data.draw(cases.image_file(folder))),
                         (read_orthophoto, data.draw(cases.orthophoto(folder)))):
        try:
            pixels = reader(path)
        except EngineError as error:
            assert "\n" not in str(error)
            continue
        rgb = getattr(pixels, "rgb", pixels)
        assert rgb.dtype == np.uint8 and rgb.ndim == 3 and rgb.shape[2] == 3


@FAST
@given(st.lists(st.one_of(st.floats(), st.floats(-1e6, 1e6)), min_size=6, max_size=6),
       st.integers(0, 200_000), st.integers(0, 200_000))
def test_every_world_file_and_header_size_is_read_or_refused_in_one_line(tmp_path_factory, values, width, height):
    """Any six numbers of a world file (NaN and infinity among them) beside a PNG whose header states any size
    (over the pixel budget: refused before OpenCV allocates)."""
    from test_resource_limits import png_header, world

    folder = tmp_path_factory.mktemp("world")
    png_header(folder / "photo.png", width, height)
    world(folder / "photo.png", values)
    try:
        photo = read_orthophoto(folder / "photo.png")
    except EngineError as error:
        assert "\n" not in str(error)
        return
    assert photo.rgb.shape[:2] == (height, width) and all(np.isfinite(photo.transform))


def test_a_world_file_that_is_not_finite_is_one_line_from_batch_and_reconstruct(root, tmp_path):
    """Issue 39: a GEOS traceback from batch, and NaN written into reconstruct's CityJSON (a JSON that is not)."""
    image = tmp_path / "ortho.png"
    cv2.imwrite(str(image), np.full((96, 96, 3), 90, np.uint8))
    image.with_suffix(".pgw").write_text("0.1\n0\n0\n-0.1\nnan\n5700000\n")
    square = {"type": "Polygon", "coordinates": cases.square(cases.ORIGIN[0] + 1, cases.ORIGIN[1] - 1, 3)}
    footprints = tmp_path / "f.geojson"
    footprints.write_text(json.dumps({"type": "FeatureCollection", "features": [{"type": "Feature",
                                                                                 "geometry": square}]}))
    earlier = cases.earlier_run(tmp_path / "earlier", folder=True)
    refused = assert_clean(["batch", "--image", str(image), "--footprints", str(footprints), "--out", str(earlier)],
                           earlier, [earlier / "manifest.json"])
    assert refused.kind == "refused" and "not finite" in refused.stderr, refused.stderr
    house = tmp_path / "house.jpg"
    house.write_bytes(EXAMPLE_IMAGE.read_bytes())
    house.with_suffix(".jgw").write_text("0.05\n0\n0\n-0.05\n500000\ninf\n")
    city = tmp_path / "x.city.json"
    assert_clean(["reconstruct", str(house), "--out", str(tmp_path / "x.ply"), "--cityjson-out", str(city)], earlier,
                 [])
    if city.exists():  # reconstruct takes an image it cannot georeference in pixel units: JSON all the same
        json.loads(city.read_text(), parse_constant=lambda constant: pytest.fail(f"{constant} in {city}"))


def test_the_issue_s_inputs_get_their_own_line(root, tmp_path):
    """The cases issue 30 lists, each with the line it now gets."""
    from engine.geo.orthophoto import write_geotiff
    from engine.heights.rule import building_heights

    ortho = tmp_path / "ortho.tif"
    write_geotiff(ortho, np.zeros((96, 96, 3), np.uint8), (0.1, 0, cases.ORIGIN[0], 0, -0.1, cases.ORIGIN[1]), None)
    footprints = tmp_path / "f.geojson"
    earlier = cases.earlier_run(tmp_path / "earlier", folder=True)
    crs = {"type": "name", "properties": {"name": cases.CRS}}

    def batch(document, *options):
        footprints.write_text(json.dumps(document))
        return assert_clean(["batch", "--image", str(ortho), "--footprints", str(footprints), "--out", str(earlier),
                             *options], earlier, [earlier / "manifest.json"])

    for features, said in ((5, "'features' is a number"), ("x", "'features' is a string"),
                           (None, "'features' is a null")):
        assert said in batch({"type": "FeatureCollection", "crs": crs, "features": features}).stderr
    assert "hold no features" in batch({"type": "FeatureCollection", "crs": crs, "features": []}).stderr
    square = {"type": "Polygon", "coordinates": cases.square(cases.ORIGIN[0] + 1, cases.ORIGIN[1] - 1, 3)}
    one = {"type": "FeatureCollection", "crs": crs, "features": [{"type": "Feature", "geometry": square}]}
    assert "--limit must be at least 1, not 0" in batch(one, "--limit=0").stderr
    assert "--margin must be at least 0, not -50.0" in batch(one, "--margin=-50").stderr
    assert "--eave-height must be a positive number, not -3.0" in batch(one, "--eave-height=-3").stderr
    assert "--ridge-height 4 m is below the eave height 6 m" in batch(one, "--eave-height=6",
                                                                      "--ridge-height=4").stderr
    assert "a GeoTIFF without one" in batch({**one, "crs": None}).stderr
    for value in ("inf", "1e300", "1e-6", "nan"):
        refused = assert_clean(["reconstruct", str(ortho), "--out", str(tmp_path / "x.ply"), f"--gsd={value}"],
                               earlier, [])
        assert refused.kind == "refused" and refused.stderr.startswith("error: --gsd"), refused.stderr

    def reason(geometry):
        return read_geometry(geometry, None)[1]

    assert reason({"type": "Polygon", "coordinates": [[["a", "b"], ["c", "d"], ["e", "f"], ["a", "b"]]]}) != \
        reason({"type": "Polygon", "coordinates": [[[0, 0], [1, 1]]]})
    bom = tmp_path / "bom.geojson"
    bom.write_bytes(b"\xef\xbb\xbf" + json.dumps(one).encode())
    assert len(read_footprints(bom, cases.CRS)) == 1
    heights = building_heights(4.0, attributes={"height": 10, "min_height": 12})
    assert heights.source == "default" and "not above min_height" in heights.notes[0]
    assert building_heights(4.0, attributes={"height": -5}).source == "default"
    assert any("outside the plausible" in note for note in building_heights(4.0, attributes={"height": 5000}).notes)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_subcommand_s_help_exits_0(command):
    done = subprocess.run([sys.executable, "-m", "engine", command, "--help"], cwd=REPO, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr


def test_a_refusal_from_the_command_line_is_one_line_without_a_traceback(tmp_path):
    done = subprocess.run([sys.executable, "-m", "engine", "reconstruct", "missing.png", "--out",
                           str(tmp_path / "x.ply"), "--gsd", "inf"], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        "error: --gsd must be a finite number, not inf"]
    assert not (tmp_path / "x.ply").exists()
