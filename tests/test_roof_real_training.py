"""Training the roof network on real tiles of other imagery: building and no-building rows, the sensor
degradations, and the learning curve's held-out figures (on tiles drawn here, laid out as realworld-train)."""
import csv
import json

import cv2
import numpy as np
import pytest
import torch

from engine.data.degrade import band_mix_grey, coarsen, haze, high_bit_depth, jpeg, random_degradation
from engine.errors import EngineError

HELD_OUT = "spacenet1-rio-wv2"  # one of engine.data.realworld.HELD_OUT_SOURCES


def draw_tile(rng, boxes, size=200):
    """A textured ground with grey roofs at ``boxes`` (top, left, height, width), and its union mask."""
    image = np.clip(rng.normal((90, 110, 70), 12, (size, size, 3)), 0, 255).astype(np.uint8)
    mask = np.zeros((size, size), np.uint8)
    for top, left, height, width in boxes:
        image[top:top + height, left:left + width] = rng.integers(150, 220)
        mask[top:top + height, left:left + width] = 255
    return image, mask


@pytest.fixture
def realworld_tiles(tmp_path):
    """A training source and a held-out one, one tile each with three whole buildings and one cut by the edge."""
    rng = np.random.default_rng(0)
    rows = []
    for source in ("toy-aerial", HELD_OUT):
        (tmp_path / source).mkdir()
        image, mask = draw_tile(rng, [(20, 20, 30, 40), (90, 100, 40, 30), (140, 30, 35, 35), (0, 150, 20, 30)])
        cv2.imwrite(str(tmp_path / source / "tile.png"), image[..., ::-1])
        cv2.imwrite(str(tmp_path / source / "mask.png"), mask)
        rows.append({"source": source, "image": f"{source}/tile.png", "label": "", "mask": f"{source}/mask.png",
                     "width": 200, "height": 200, "gsd_m": "0.3", "n_buildings": 4, "kind": "aerial", "note": ""})
    with open(tmp_path / "index.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    return tmp_path


def test_real_rows_keep_the_held_out_source_apart_and_negatives_have_no_building(realworld_tiles):
    from engine.training.roofnet import load_real_set

    real, held_out = load_real_set(realworld_tiles, validation_count=10)
    # three whole buildings of the training source, framed twice; the edge's cut one is left out
    assert len(real["positive"]) == 6 and len(held_out["positive"]) == 3
    assert real["mask"][real["positive"]].flatten(1).any(1).all()
    assert not real["mask"][real["negative"]].any() and not held_out["mask"][held_out["negative"]].any()
    assert len(held_out["negative"]) == 3
    # the held-out tile's crops are not among the training rows
    held_image = held_out["image"][held_out["positive"][0]]
    assert not any(torch.equal(held_image, image) for image in real["image"])


def test_a_batch_with_real_rows_teaches_them_only_the_mask_and_never_gives_a_negative_its_mask(
        realworld_tiles, synthetic_prepared):
    from engine.training.roofnet import draw_batch, load_real_set, load_training_set

    train, base_count = load_training_set(synthetic_prepared)
    train["height_weight"] = torch.ones(len(train.pop("rise")))
    real, _ = load_real_set(realworld_tiles, validation_count=2)
    generator = torch.Generator().manual_seed(0)
    batch, extra_rows, given = draw_batch(train, generator, 16, base_count, None, 1.0, real, real_share=0.25,
                                          negative_share=0.25, degrade=1.0)
    assert len(batch["image"]) == 16 and not extra_rows.any()
    dataset_rows, real_rows, negative_rows = slice(0, 8), slice(8, 12), slice(12, 16)
    assert batch["roof"][dataset_rows].any() and not batch["roof"][8:].any()
    assert (batch["height_weight"][8:] == 0).all() and (batch["height_weight"][dataset_rows] == 1).all()
    assert batch["mask"][real_rows].flatten(1).any(1).all() and not batch["mask"][negative_rows].any()
    assert given[:12].all() and not given[negative_rows].any()  # mask_given 1.0: all but the negatives


def test_the_degradations_model_their_sensors():
    rng = np.random.default_rng(1)
    image = np.clip(rng.normal(120, 40, (64, 64, 3)), 0, 255).astype(np.uint8)
    image[16:48, 16:48] = (200, 60, 40)
    detail = lambda pixels: float(np.abs(np.diff(pixels.astype(np.float32), axis=1)).mean())
    coarse = coarsen(image, 4.0)
    assert coarse.shape == image.shape and coarse.dtype == np.uint8 and detail(coarse) < 0.3 * detail(image)
    assert coarsen(image, 1.0) is image
    grey = band_mix_grey(image, (1.0, 0.0, 0.0))
    assert (grey[..., 0] == image[..., 0]).all() and (grey[..., 1] == grey[..., 2]).all()
    # a 16-bit recording read back through inference's stretch keeps the picture (its contrast stretched)
    restored = high_bit_depth(image, 16).astype(np.float32)
    assert np.corrcoef(restored.ravel(), image.astype(np.float32).ravel())[0, 1] > 0.98
    assert np.abs(jpeg(image, 30).astype(int) - image).mean() > 1
    hazy = haze(image, 0.5)
    assert hazy.std() < 0.6 * image.std() and hazy.mean() > image.mean()
    chained = random_degradation(image, np.random.default_rng(3))
    assert chained.shape == image.shape and chained.dtype == np.uint8


@pytest.mark.slow
def test_a_run_with_real_tiles_logs_their_held_out_iou_and_refusals(realworld_tiles, synthetic_prepared, tmp_path):
    from engine.nets.roofnet import RoofNetConfig
    from engine.training.roofnet import train_roofnet

    tiny = RoofNetConfig(resolution=56, widths=(8, 16), groups=4)
    out = tmp_path / "run"
    train_roofnet(out, {"data": synthetic_prepared, "steps": 2, "batch_size": 8, "network": tiny,
                        "validate_buildings": 1, "real_data": realworld_tiles, "real_share": 0.25,
                        "negative_share": 0.25, "degrade": 0.5})
    curve = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    last = [row for row in curve if "real_mask_iou" in row][-1]
    assert 0 <= last["real_mask_iou"] <= 1 and 0 <= last["real_negatives_refused"] <= 1
    assert 0 <= last["val_buildings_refused"] <= 1
    state = torch.load(out / "state.pt", weights_only=True)
    assert state["training"]["real_data"] == str(realworld_tiles.resolve())


def test_real_shares_need_real_tiles_and_room_for_the_dataset(synthetic_prepared, tmp_path):
    from engine.training.settings import RoofNetTraining

    with pytest.raises(EngineError, match="--real-share and --negative-share draw from real tiles: give --real-data"):
        RoofNetTraining(data=synthetic_prepared, negative_share=0.2)
    with pytest.raises(EngineError, match="their sum must be below 1"):
        RoofNetTraining(data=synthetic_prepared, real_data=tmp_path, real_share=0.6, negative_share=0.4)
    with pytest.raises(EngineError, match="--degrade must be at most 1"):
        RoofNetTraining(data=synthetic_prepared, degrade=1.5)


def test_a_weight_average_lies_between_the_network_and_its_fine_tune(tmp_path):
    import subprocess
    import sys

    from engine.nets.checkpoints import load_roofnet, save_roofnet
    from engine.nets.config import RoofNetConfig
    from engine.nets.roofnet import RoofNet

    torch.manual_seed(0)
    small = RoofNetConfig(widths=(8, 16, 16, 16), groups=4)
    base, tuned, other = RoofNet(small), RoofNet(small), RoofNet(RoofNetConfig(widths=(8, 16, 16, 32), groups=4))
    save_roofnet(tmp_path / "base.pt", base)
    save_roofnet(tmp_path / "tuned.pt", tuned)
    save_roofnet(tmp_path / "other.pt", other)

    def average(*args):
        return subprocess.run([sys.executable, "-m", "bench.reproduce.10_weight_average", "--base",
                               tmp_path / "base.pt", *map(str, args)], capture_output=True, text=True)

    done = average("--fine-tuned", tmp_path / "tuned.pt", "--share", 0.25, "--out", tmp_path / "mean.pt")
    assert done.returncode == 0, done.stderr
    mean = load_roofnet(tmp_path / "mean.pt").state_dict()
    for key, value in tuned.state_dict().items():
        assert torch.allclose(mean[key], 0.75 * base.state_dict()[key] + 0.25 * value, atol=1e-6)
    payload = torch.load(tmp_path / "mean.pt", weights_only=True)
    assert payload["extra"]["weight_average"]["share"] == 0.25
    for args, why in ((("--fine-tuned", tmp_path / "other.pt"), "differ in shape"),
                      (("--fine-tuned", tmp_path / "tuned.pt", "--share", 1.5), "must lie in 0..1")):
        done = average(*args, "--out", tmp_path / "bad.pt")
        assert done.returncode == 2 and why in done.stderr and not (tmp_path / "bad.pt").exists()
