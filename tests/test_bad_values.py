"""Bad values get one line naming the input and the fix (issue 39, items 7 and 8): the pixel budget's flag,
nodata and NaN orthophotos in a batch, a world file that is not finite in ``reconstruct``, and prepared-dataset
indexes whose entries lack fields or hold the wrong types. Each on real files, through the real commands."""
import json
import os
import shutil
import sys

import numpy as np
import pytest
import rasterio
from affine import Affine

from helpers import EXAMPLE_IMAGE, REPO
from test_resource_limits import png_header, world
from engine.batch import Settings, run_batch
from engine.core.imaging import MAX_PIXELS_VARIABLE
from engine.data.dataset import LAYOUT_VERSION, PreparedDataset
from engine.errors import EngineError
from engine.geo.orthophoto import read_orthophoto

sys.path.insert(0, str(REPO / "examples"))
from make_block import CRS, make_block  # noqa: E402

SETTINGS = Settings(points=300, batch_size=2)


def one_line(capsys) -> str:
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1, lines
    return lines[0]


def snapshot(folder):
    return {path: path.read_bytes() for path in sorted(folder.rglob("*")) if path.is_file()}


@pytest.fixture(scope="module")
def block(tmp_path_factory):
    return make_block(tmp_path_factory.mktemp("block"), count=4)


def test_the_pixel_budget_is_a_flag_named_by_the_refusal(block, tmp_path, capsys, monkeypatch):
    from engine.cli import main

    monkeypatch.delenv(MAX_PIXELS_VARIABLE, raising=False)
    png_header(tmp_path / "big.png", 30_000, 30_000)
    world(tmp_path / "big.png", (0.1, 0, 0, -0.1, 500000.05, 5539999.95))  # over the block
    command = ["batch", "--image", str(tmp_path / "big.png"), "--footprints", block["geojson"], "--out",
               str(tmp_path / "out"), "--quiet"]
    assert main(command) == 2
    line = one_line(capsys)
    assert "30,000 x 30,000 pixels, over the limit" in line and "--max-pixels 900000000" in line
    # Raised by the flag, the budget passes it: what stops it then is its truncated data, as OpenCV finds.
    assert main([*command, "--max-pixels", "900000000"]) == 2
    assert "not a readable" in one_line(capsys)
    assert MAX_PIXELS_VARIABLE not in os.environ  # the flag holds for its command only
    assert not (tmp_path / "out").exists()
    with pytest.raises(SystemExit) as refused:
        main([*command, "--max-pixels", "0"])
    assert refused.value.code == 2 and "--max-pixels: '0' is not a positive whole number" in one_line(capsys)


def write_float_geotiff(path, photo, nan_boxes=()):
    """The block's orthophoto as float32 bands, NaN inside each of ``nan_boxes`` (col0, row0, col1, row1)."""
    bands = np.moveaxis(photo.rgb, -1, 0).astype(np.float32)
    for col0, row0, col1, row1 in nan_boxes:
        bands[:, row0:row1, col0:col1] = np.nan
    with rasterio.open(path, "w", driver="GTiff", width=bands.shape[2], height=bands.shape[1], count=3,
                       dtype="float32", crs=CRS, transform=Affine(*photo.transform)) as target:
        target.write(bands)
    return path


def house_box(photo, house, grow: int = 0):
    cols, rows = photo.to_pixels(house["outline"]).T
    return (int(cols.min()) - grow, int(rows.min()) - grow, int(np.ceil(cols.max())) + grow,
            int(np.ceil(rows.max())) + grow)


def test_a_building_on_nan_pixels_fails_alone_saying_why_and_one_partly_on_them_is_warned(block, tmp_path):
    photo = read_orthophoto(block["tif"])
    col0, row0, col1, row1 = house_box(photo, block["houses"][1])
    image = write_float_geotiff(tmp_path / "nan.tif", photo, [house_box(photo, block["houses"][0], grow=10),
                                                                (col0, row0, (col0 + col1) // 2, row1)])
    manifest = run_batch(image, block["geojson"], tmp_path / "out", settings=SETTINGS, workers=1)
    entries = {entry["id"]: entry for entry in manifest["buildings"]}
    assert entries["H0000"]["status"] == "failed" and "all nodata" in entries["H0000"]["reason"]
    assert not list((tmp_path / "out/buildings").glob("H0000.*"))
    assert [entries[name]["status"] for name in ("H0001", "H0002", "H0003")] == ["done"] * 3
    assert any("pixels in the orthophoto are nodata" in warning for warning in entries["H0001"]["warnings"])
    assert not any("nodata" in warning for warning in entries["H0002"]["warnings"])


@pytest.mark.parametrize("kind", ["NaN", "nodata value"])
def test_an_orthophoto_that_is_all_nodata_is_refused_up_front_in_one_line(block, tmp_path, capsys, kind):
    from engine.cli import main

    photo = read_orthophoto(block["tif"])
    image = tmp_path / "empty.tif"
    if kind == "NaN":
        write_float_geotiff(image, photo, [(0, 0, photo.rgb.shape[1], photo.rgb.shape[0])])
    else:
        with rasterio.open(image, "w", driver="GTiff", width=photo.rgb.shape[1], height=photo.rgb.shape[0],
                           count=3, dtype="uint8", crs=CRS, transform=Affine(*photo.transform), nodata=0) as target:
            target.write(np.zeros((3, *photo.rgb.shape[:2]), np.uint8))
    assert main(["batch", "--image", str(image), "--footprints", block["geojson"], "--out", str(tmp_path / "out"),
                 "--quiet"]) == 2
    assert "holds no data: every pixel is nodata" in one_line(capsys)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_reconstruct_refuses_a_world_file_that_is_not_finite_and_writes_nothing(tmp_path, capsys, bad):
    from engine.cli import main

    image = shutil.copy(EXAMPLE_IMAGE, tmp_path / "house.jpg")
    (tmp_path / "house.jgw").write_text(f"0.1\n0\n0\n-0.1\n{bad}\n5000000.0\n")
    before = snapshot(tmp_path)
    assert main(["reconstruct", str(image), "--out", str(tmp_path / "house.ply"), "--cityjson-out",
                 str(tmp_path / "house.city.json")]) == 2
    assert "georeference that is not finite" in one_line(capsys)
    assert snapshot(tmp_path) == before


GOOD = {"name": "b0", "split": "val"}


@pytest.mark.parametrize("index, named", [
    ({"buildings": [GOOD, {"split": "val"}]}, "building entry 1 has no 'name'"),
    ({"buildings": [GOOD, {"name": 7, "split": "val"}]}, "building entry 1 has no 'name'"),
    ({"buildings": [GOOD, {"name": "../../elsewhere", "split": "val"}]}, "building entry 1 has no 'name'"),
    ({"buildings": [GOOD, {"name": "b1"}]}, "building entry 1 ('b1') has 'split' None"),
    ({"buildings": [GOOD, {"name": "b1", "split": ["val"]}]}, "building entry 1 ('b1') has 'split' ['val']"),
    ({"buildings": [["b1", "val"]]}, "building entry 0 is a list, not an object"),
    ({"buildings": {"b0": GOOD}}, "its 'buildings' is a object, not a list"),
    ({"buildings": [GOOD], "points": "many"}, "its 'points' is 'many', not a whole number"),
])
def test_a_dataset_index_with_bad_entries_is_refused_naming_the_entry(tmp_path, capsys, index, named):
    from engine.cli import main

    data = tmp_path / "data"
    data.mkdir()
    (data / "index.json").write_text(json.dumps({"version": LAYOUT_VERSION, "points": 100, "size": 64, **index}))
    with pytest.raises(EngineError, match=r"index\.json: " + named.replace("(", r"\(").replace(")", r"\)")
                       .replace("[", r"\[").replace("]", r"\]")):
        PreparedDataset(data, split="val")
    assert main(["evaluate", "--data", str(data), "--out", str(tmp_path / "metrics.json"), "--limit", "1"]) == 2
    assert named in one_line(capsys)
    assert not (tmp_path / "metrics.json").exists()


def test_train_refuses_a_dataset_index_with_a_bad_entry_in_one_line(tmp_path, capsys):
    from engine.cli import main

    data = tmp_path / "data"
    data.mkdir()
    (data / "index.json").write_text(json.dumps({"version": LAYOUT_VERSION, "points": 100, "size": 64,
                                                 "buildings": [{"name": "b0", "split": "train"}, "b1"]}))
    assert main(["train", "--data", str(data), "--out", str(tmp_path / "run"), "--steps", "1"]) == 2
    assert "building entry 1 is a string, not an object" in one_line(capsys)
