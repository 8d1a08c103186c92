import numpy as np
import pytest
import torch

from engine.nets.config import get_config
from engine.errors import EngineError
from engine.core.files import read_ply, write_ply
from engine.nets.checkpoints import load_model, save_checkpoint
from engine.training.metrics import cloud_metrics
from engine.nets.denoiser import build_model
from engine.roof.prior import BuildingPrior, extrusion_in_source


def brute_force(predicted, truth):
    squared = ((predicted[:, None, :] - truth[None, :, :]) ** 2).sum(-1)
    forward, backward = squared.min(1), squared.min(0)

    def f(p, r):
        return 0.0 if p + r == 0 else 2 * p * r / (p + r)

    return {"cd": forward.mean() + backward.mean(),
            "f_0.001": f((forward < 0.001).mean(), (backward < 0.001).mean()),
            "f_0.02": f((np.sqrt(forward) < 0.02).mean(), (np.sqrt(backward) < 0.02).mean())}


def test_metrics_agree_with_brute_force():
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(700, 3)) * 0.3
    predicted = truth[:500] + rng.normal(size=(500, 3)) * 0.02
    got, expected = cloud_metrics(predicted, truth), brute_force(predicted, truth)
    for key in expected:
        assert got[key] == pytest.approx(expected[key], rel=1e-9, abs=1e-12)
    assert 0 < got["f_0.001"] < 1 and 0 < got["f_0.02"] < 1


def test_identical_clouds_score_perfectly():
    cloud = np.random.default_rng(1).random((300, 3))
    assert cloud_metrics(cloud, cloud) == {"cd": 0.0, "f_0.001": 1.0, "f_0.02": 1.0}


def test_flat_roof_baseline_is_worse_than_the_hip_prior_on_a_hip_house(rectangle_mask):
    from engine.core.camera import Letterbox
    from engine.core.imaging import letterbox_mask

    box = Letterbox(width=500, height=300)
    prior = BuildingPrior(letterbox_mask(rectangle_mask), box)
    flat = extrusion_in_source(letterbox_mask(rectangle_mask), box, 10000, "flat")
    assert flat[:, 2].max() == pytest.approx(110.0)
    assert prior.points[:, 2].max() == pytest.approx(145.0, abs=1.0)
    truth = BuildingPrior(letterbox_mask(rectangle_mask), box, seed=5).normalised
    assert cloud_metrics(prior.normalised, truth)["f_0.001"] > cloud_metrics(prior.to_normalised(flat), truth)["f_0.001"]


def test_ply_round_trip_keeps_attributes(tmp_path):
    points = np.random.default_rng(2).random((50, 3)).astype(np.float32)
    write_ply(tmp_path / "cloud.ply", points, {"height": points[:, 2]})
    back, extra = read_ply(tmp_path / "cloud.ply")
    np.testing.assert_array_equal(back, points)
    np.testing.assert_array_equal(extra["height"], points[:, 2])
    assert list(tmp_path.iterdir()) == [tmp_path / "cloud.ply"]  # no temporary left behind


def test_checkpoint_round_trip_and_clear_errors(tmp_path):
    config = get_config("ccd3dr", width=8, voxel_resolution=4, blocks=1, feature_channels=4)
    model = build_model(config)
    save_checkpoint(tmp_path / "model.pt", model, config, {"step": 7})
    loaded, payload = load_model(tmp_path / "model.pt")
    assert loaded.config == config and payload["extra"]["step"] == 7
    for key, value in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[key], value)

    with pytest.raises(EngineError, match="not found"):
        load_model(tmp_path / "missing.pt")
    (tmp_path / "corrupt.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(EngineError, match="corrupt"):
        load_model(tmp_path / "corrupt.pt")
    other = get_config("ccd3dr", width=16, voxel_resolution=4, blocks=1, feature_channels=4)
    payload = torch.load(tmp_path / "model.pt", weights_only=True)
    payload["config"] = other.to_dict()  # weights of one shape under the configuration of another
    torch.save(payload, tmp_path / "wrong.pt")
    with pytest.raises(EngineError, match="does not fit"):
        load_model(tmp_path / "wrong.pt")
