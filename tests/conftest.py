"""Shared fixtures. Tests that need ../shared skip cleanly where it is absent."""
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATASET = REPO.parent / "shared" / "datasets" / "RoofGraphDataset"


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
