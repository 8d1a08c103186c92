"""Shared fixtures (the helpers they use are in helpers.py). Tests that need ../shared skip cleanly where it is
absent."""
import numpy as np
import pytest

from helpers import SHARED_DATASET, TINY, make_building, names_in_splits


@pytest.fixture
def shared_dataset():
    if not (SHARED_DATASET / "dt_roof_image").is_dir():
        pytest.skip("../shared/datasets/RoofGraphDataset is not beside this checkout")
    return SHARED_DATASET


@pytest.fixture
def rectangle_mask():
    mask = np.zeros((300, 500), dtype=bool)
    mask[50:250, 100:400] = True
    return mask


@pytest.fixture(scope="session")
def synthetic_prepared(tmp_path_factory):
    """A prepared dataset of four synthetic houses (three train, one val), 2,000 points each."""
    from engine.data.prepare import prepare_dataset

    root = tmp_path_factory.mktemp("synthetic")
    shapes = [((260, 180), (60.0, 200.0, 50.0, 130.0), "gable"), ((260, 420), (40.0, 230.0, 60.0, 380.0), "hip"),
              ((300, 300), (30.0, 270.0, 40.0, 250.0), "hip"), ((320, 240), (50.0, 280.0, 40.0, 190.0), "gable")]
    for name, ((width, height), box, roof) in zip(names_in_splits(3, 1), shapes):
        make_building(root / "source", name, width=width, height=height, box=box, roof=roof)
    prepare_dataset(root / "source", root / "prepared", points=2000, workers=1, progress=False)
    return root / "prepared"


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory):
    """An untrained aim2pc-shaped model small enough for fast tests (real code, random weights)."""
    import torch

    from engine.nets.config import get_config
    from engine.nets.checkpoints import save_checkpoint
    from engine.nets.denoiser import build_model

    torch.manual_seed(0)
    config = get_config("aim2pc", **TINY)
    model = build_model(config)
    for parameter in model.network.head[-1].parameters():  # a model that moves points, unlike the zero init
        torch.nn.init.normal_(parameter, std=0.05)
    path = tmp_path_factory.mktemp("checkpoint") / "tiny.pt"
    save_checkpoint(path, model, config)
    return path
