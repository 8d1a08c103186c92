"""Resources and bad values refused up front, in one line (issue 39, items 7 and 8), on real crafted files:
images over the pixel budget from their headers, transforms that are not finite, torchrun's environment,
checkpoint configurations, training values that overflow."""
import os
import re
import subprocess
import sys
import time
import tracemalloc
import zlib

import cv2
import numpy as np
import pytest
import rasterio
import torch
from affine import Affine

from engine.core.imaging import MAX_PIXELS_VARIABLE, header_size, read_image, to_rgb8
from engine.errors import EngineError
from engine.geo.orthophoto import read_orthophoto, read_orthophoto_header, write_geotiff
from engine.nets.checkpoints import CHECKPOINT_FORMAT, ROOFNET_FORMAT, load_model, read_roofnet
from engine.nets.config import RoofNetConfig, get_config
from engine.settings import (WORKER_MEMORY, BatchRun, SettingError, machine_memory, most_workers,
                             torchrun_environment)
from helpers import EXAMPLE_IMAGE, REPO

UTM = "EPSG:32631"
TRANSFORM = (0.1, 0.0, 500000.0, 0.0, -0.1, 5000000.0)


def png_header(path, width: int, height: int) -> None:
    """A PNG whose header states width x height, with one tiny (too short) image data chunk after it."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")

    ihdr = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 16))
                     + chunk(b"IEND", b""))


def empty_geotiff(path, width: int, height: int) -> None:
    """A GeoTIFF of width x height pixels none of whose tiles is written (a few kB on disk)."""
    with rasterio.open(path, "w", driver="GTiff", width=width, height=height, count=3, dtype="uint8", crs=UTM,
                       transform=Affine(*TRANSFORM), tiled=True, compress="deflate", sparse_ok=True, bigtiff="yes"):
        pass


def world(path, values=(0.1, 0.0, 0.0, -0.1, 500000.05, 4999999.95)) -> None:
    path.with_suffix(".pgw").write_text("\n".join(map(str, values)) + "\n")


def test_header_sizes_are_those_of_the_decoded_images(tmp_path):
    image = np.random.default_rng(0).integers(0, 255, (37, 53, 3)).astype(np.uint8)
    for suffix in (".png", ".jpg"):
        cv2.imwrite(str(tmp_path / f"photo{suffix}"), image)
        assert header_size(tmp_path / f"photo{suffix}") == (53, 37)
    cv2.imwrite(str(tmp_path / "photo.tif"), image)
    assert header_size(tmp_path / "photo.tif") == (53, 37)
    (tmp_path / "photo.bmp").write_bytes(cv2.imencode(".bmp", image)[1].tobytes())
    assert header_size(tmp_path / "photo.bmp") is None  # another format: OpenCV's own limit holds


def test_tiff_header_sizes_in_either_byte_order_and_as_bigtiff(tmp_path):
    for big in (True, False):
        with rasterio.open(tmp_path / "wide.tif", "w", driver="GTiff", width=70_000, height=300, count=1,
                           dtype="uint8", crs=UTM, transform=Affine(*TRANSFORM), tiled=True, sparse_ok=True,
                           bigtiff="yes" if big else "no"):
            pass
        assert header_size(tmp_path / "wide.tif") == (70_000, 300)
    # Motorola byte order, written by hand: ImageWidth a SHORT, ImageLength a LONG
    entries = (256).to_bytes(2, "big") + (3).to_bytes(2, "big") + (1).to_bytes(4, "big") + (53).to_bytes(2, "big") \
        + bytes(2) + (257).to_bytes(2, "big") + (4).to_bytes(2, "big") + (1).to_bytes(4, "big") \
        + (37).to_bytes(4, "big")
    (tmp_path / "motorola.tif").write_bytes(b"MM\0*" + (8).to_bytes(4, "big") + (2).to_bytes(2, "big") + entries
                                            + bytes(4))
    assert header_size(tmp_path / "motorola.tif") == (53, 37)


@pytest.mark.filterwarnings("ignore::rasterio.errors.NotGeoreferencedWarning")  # a plain TIFF, as meant
def test_a_plain_tiff_over_the_budget_is_refused_from_its_header(tmp_path):
    with rasterio.open(tmp_path / "plain.tif", "w", driver="GTiff", width=30_000, height=30_000, count=3,
                       dtype="uint8", tiled=True, sparse_ok=True):
        pass
    with pytest.raises(EngineError, match="30,000 x 30,000 pixels, over the limit"):
        read_image(tmp_path / "plain.tif")


def test_a_geotiff_whose_header_says_100000_squared_is_refused_before_any_allocation(tmp_path):
    path = tmp_path / "huge.tif"
    empty_geotiff(path, 100_000, 100_000)
    started = time.monotonic()
    with pytest.raises(EngineError, match=f"100,000 x 100,000 pixels.*{MAX_PIXELS_VARIABLE}") as refused:
        read_orthophoto(path)
    assert time.monotonic() - started < 5
    assert "\n" not in str(refused.value)
    header = read_orthophoto_header(path)  # what the add-on's panel reads on every redraw: the header only
    assert (header.width, header.height, header.transform) == (100_000, 100_000, TRANSFORM)


def test_the_budget_refuses_30000_squared_and_takes_20000_squared(tmp_path):
    for side in (30_000, 20_000):
        png_header(tmp_path / f"side{side}.png", side, side)
        world(tmp_path / f"side{side}.png")
    with pytest.raises(EngineError, match="30,000 x 30,000 pixels, over the limit"):
        read_orthophoto(tmp_path / "side30000.png")
    with pytest.raises(EngineError, match="30,000 x 30,000 pixels, over the limit"):
        read_image(tmp_path / "side30000.png")
    # 20,000 x 20,000 passes the budget: what stops it is its truncated data, as OpenCV finds
    with pytest.raises(EngineError, match="not a readable"):
        read_orthophoto(tmp_path / "side20000.png")


def test_the_environment_raises_the_budget_and_a_bad_value_is_one_line(tmp_path, monkeypatch):
    png_header(tmp_path / "big.png", 30_000, 30_000)
    monkeypatch.setenv(MAX_PIXELS_VARIABLE, str(30_000 * 30_000))
    with pytest.raises(EngineError, match="not a readable"):  # past the budget, to OpenCV
        read_image(tmp_path / "big.png")
    monkeypatch.setenv(MAX_PIXELS_VARIABLE, "lots")
    with pytest.raises(EngineError, match=f"{MAX_PIXELS_VARIABLE}='lots' is not a positive whole number"):
        read_image(tmp_path / "big.png")


def test_reconstruct_refuses_an_image_over_the_budget_in_one_line_and_writes_nothing(tmp_path):
    png_header(tmp_path / "big.png", 40_000, 30_000)
    out = tmp_path / "out.ply"
    result = subprocess.run([sys.executable, "-m", "engine", "reconstruct", str(tmp_path / "big.png"), "--out",
                             str(out)], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and MAX_PIXELS_VARIABLE in result.stderr, result.stderr
    assert not out.exists()


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_a_world_file_that_is_not_finite_is_refused_in_one_line(tmp_path, bad):
    path = tmp_path / "photo.png"
    cv2.imwrite(str(path), np.full((8, 8, 3), 90, np.uint8))
    for index in (0, 4, 5):
        values = [0.1, 0.0, 0.0, -0.1, 500000.05, 4999999.95]
        values[index] = bad
        world(path, values)
        with pytest.raises(EngineError, match="georeference that is not finite") as refused:
            read_orthophoto(path)
        assert "\n" not in str(refused.value)


def test_a_geotiff_whose_transform_is_not_finite_is_refused_in_one_line(tmp_path):
    path = tmp_path / "photo.tif"
    write_geotiff(path, np.full((8, 8, 3), 90, np.uint8), (0.1, 0.0, float("nan"), 0.0, -0.1, 5000000.0), UTM)
    with pytest.raises(EngineError, match="georeference that is not finite"):
        read_orthophoto(path)


TORCHRUN_VARIABLES = ("WORLD_SIZE", "RANK", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


@pytest.mark.parametrize("environment, refusal", [
    ({"WORLD_SIZE": "2", "RANK": "0"}, "WORLD_SIZE=2 needs MASTER_ADDR and MASTER_PORT"),
    ({"WORLD_SIZE": "2", "RANK": "1", "MASTER_ADDR": "127.0.0.1"}, "WORLD_SIZE=2 needs MASTER_PORT"),
    ({"WORLD_SIZE": "abc"}, "WORLD_SIZE='abc' must be a whole number, at least 1"),
    ({"WORLD_SIZE": "0"}, "WORLD_SIZE='0' must be a whole number, at least 1"),
    ({"WORLD_SIZE": "2", "RANK": "2", "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": "29500"},
     "RANK=2 must be below WORLD_SIZE=2"),
    ({"RANK": "-1"}, "RANK='-1' must be a whole number, at least 0"),
    ({"WORLD_SIZE": "2", "RANK": "0", "LOCAL_RANK": "x"}, "LOCAL_RANK='x' must be a whole number"),
])
@pytest.mark.parametrize("command", ["batch", "train"])
def test_an_environment_torchrun_would_not_set_is_refused_in_one_line(tmp_path, environment, refusal, command):
    """Before any input is read (the inputs named here do not exist), and nothing is written."""
    env = {key: value for key, value in os.environ.items() if key not in TORCHRUN_VARIABLES} | environment
    arguments = {"batch": ["batch", "--image", str(tmp_path / "photo.tif"), "--footprints",
                           str(tmp_path / "footprints.geojson"), "--out"],
                 "train": ["train", "--data", str(tmp_path / "data"), "--out"]}[command]
    result = subprocess.run([sys.executable, "-m", "engine", *arguments, str(tmp_path / "out")], cwd=REPO,
                            capture_output=True, text=True, timeout=300, env=env)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and refusal in result.stderr, result.stderr
    assert not (tmp_path / "out").exists()


def test_torchrun_environments_give_their_rank_and_world(monkeypatch):
    for name in TORCHRUN_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    assert torchrun_environment() == (0, 1)
    for name, value in {"WORLD_SIZE": "4", "RANK": "3", "LOCAL_RANK": "1", "MASTER_ADDR": "127.0.0.1",
                        "MASTER_PORT": "29500"}.items():
        monkeypatch.setenv(name, value)
    assert torchrun_environment() == (3, 4)


def crafted_checkpoint(path, file_format: str, config) -> None:
    """A checkpoint with a valid header and ``config``, and no weights (the configuration is read first)."""
    torch.save({"format": file_format, "version": 1, "config": config, "model": {}, "extra": {}}, path)


@pytest.mark.parametrize("change, refusal", [
    ({"width": 10**6}, "width must lie in 1..512, not 1000000"),
    ({"width": "32"}, "width must be a whole number, not '32'"),
    ({"voxel_resolution": [16, 16]}, "voxel_resolution must be a whole number"),
    ({"beta_end": float("nan")}, "beta_end must be a finite number, not nan"),
    ({"conditioning": "features"}, "conditioning must be a list of names, not 'features'"),
    ({"conditioning": [3]}, "conditioning must be a list of names"),
    ({"blocks": True}, "blocks must be a whole number, not True"),
])
def test_a_checkpoint_config_is_checked_field_by_field_in_one_line(tmp_path, change, refusal):
    path = tmp_path / "crafted.pt"
    crafted_checkpoint(path, CHECKPOINT_FORMAT, {**get_config("aim2pc").to_dict(), **change})
    with pytest.raises(EngineError, match=re.escape(refusal)) as refused:
        load_model(path)
    assert str(path) in str(refused.value) and "\n" not in str(refused.value)


@pytest.mark.parametrize("config", [[1, 2], "aim2pc", {"width": 32}, None])
def test_a_checkpoint_whose_config_is_no_configuration_is_refused(tmp_path, config):
    path = tmp_path / "crafted.pt"
    crafted_checkpoint(path, CHECKPOINT_FORMAT, config)
    with pytest.raises(EngineError, match="is not a configuration"):
        load_model(path)


@pytest.mark.parametrize("change, refusal", [
    ({"widths": [24, 10**6]}, "widths must lie in 1..1024"),
    ({"widths": "wide"}, "widths must be a list of numbers, not 'wide'"),
    ({"groups": 0}, "groups must lie in 1..1024, not 0"),
    ({"widths": [24, 44]}, "widths [24, 44] must each be a multiple of groups 8"),
    ({"resolution": 1.5}, "resolution must be a whole number, not 1.5"),
    ({"presence_head": "yes"}, "presence_head must be true or false, not 'yes'"),
])
def test_a_roof_network_config_is_checked_field_by_field_in_one_line(tmp_path, change, refusal):
    path = tmp_path / "crafted.pt"
    crafted_checkpoint(path, ROOFNET_FORMAT, {**RoofNetConfig().to_dict(), **change})
    with pytest.raises(EngineError, match=re.escape(refusal)):
        read_roofnet(path)


def test_reconstruct_refuses_a_crafted_checkpoint_in_one_line(tmp_path):
    path = tmp_path / "crafted.pt"
    crafted_checkpoint(path, CHECKPOINT_FORMAT, {**get_config("aim2pc").to_dict(), "width": 10**6})
    out = tmp_path / "out.ply"
    result = subprocess.run([sys.executable, "-m", "engine", "reconstruct", str(EXAMPLE_IMAGE), "--checkpoint",
                             str(path), "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and "width must lie in 1..512" in result.stderr, result.stderr
    assert not out.exists()


@pytest.mark.parametrize("flag, value, refusal", [
    ("--lr", "1e308", "--lr must be at most 10.0, not 1e+308"),
    ("--seed", str(2**32), "--seed must be at most 4294967295"),
    ("--seed", "-1", "--seed must be at least 0"),
    ("--batch", str(10**8), "--batch must be at most 4096"),
    ("--steps", str(10**12), "--steps must be at most 1000000000"),
    ("--validate-buildings", str(10**9), "--validate-buildings must be at most 1000000"),
])
def test_training_values_that_would_overflow_are_refused_in_one_line(tmp_path, flag, value, refusal):
    result = subprocess.run([sys.executable, "-m", "engine", "train", "--data", str(tmp_path / "data"), "--out",
                             str(tmp_path / "out"), flag, value], cwd=REPO, capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and refusal in result.stderr, result.stderr
    assert not (tmp_path / "out").exists()


def test_workers_are_bounded_by_the_machines_memory(tmp_path):
    memory, bound = machine_memory(), most_workers()
    assert bound * WORKER_MEMORY <= memory < (bound + 1) * WORKER_MEMORY or bound == 1
    assert BatchRun(workers=bound).workers == bound
    with pytest.raises(SettingError, match=f"workers must be at most {bound} on this machine"):
        BatchRun(workers=bound + 1)
    result = subprocess.run([sys.executable, "-m", "engine", "batch", "--image", str(tmp_path / "photo.tif"),
                             "--footprints", str(tmp_path / "footprints.geojson"), "--out", str(tmp_path / "out"),
                             "--workers", str(10**6)], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert result.returncode == 2, result.stderr
    assert result.stderr.count("\n") == 1 and f"--workers must be at most {bound}" in result.stderr, result.stderr
    assert not (tmp_path / "out").exists()


def test_a_16_bit_image_is_made_8_bit_holding_one_float_band_at_a_time():
    """to_rgb8's peak beyond its input: the 8-bit output, one float64 band and the percentile's copy of it
    (19 bytes a pixel; with all three bands as floats at once it was 59)."""
    bands = np.random.default_rng(0).integers(0, 4000, (3, 1000, 1500)).astype(np.uint16)
    tracemalloc.start()
    try:
        to_rgb8(bands)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak / bands[0].size < 20


def test_the_panel_georeferences_a_100000_squared_geotiff_from_its_header_at_once(tmp_path):
    """The add-on's reconstruct panel asks on every redraw (draw()): the headers only, never the pixels."""
    from aim2pc_addon.common.georef import image_georeference

    path = tmp_path / "huge.tif"
    empty_geotiff(path, 100_000, 100_000)
    started = time.monotonic()
    located = image_georeference(str(path))
    assert time.monotonic() - started < 5
    assert located.gsd == pytest.approx(0.1) and located.corner == (500000.0, 5000000.0)
