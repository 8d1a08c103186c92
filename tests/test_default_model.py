"""The shipped checkpoint: it loads with no flags and reconstructs the bundled example."""
import numpy as np
import pytest

from helpers import EXAMPLE_IMAGE, EXAMPLE_MASK
from engine.nets.checkpoints import DEFAULT_CHECKPOINT, load_model
from engine.pipeline import reconstruct


def test_default_checkpoint_is_small_and_loads_with_its_configuration():
    assert DEFAULT_CHECKPOINT.is_file()
    assert DEFAULT_CHECKPOINT.stat().st_size < 50 * 2 ** 20
    model, payload = load_model()
    assert model.config.name == "aim2pc_refine" and payload["extra"]["step"] > 0


@pytest.mark.slow
def test_default_model_reconstructs_the_bundled_example():
    result = reconstruct(EXAMPLE_IMAGE, mask=EXAMPLE_MASK, points=4000, seed=0)
    assert result.points.shape == (4000, 3)
    # Centred at the origin of its normalised frame and inside the unit sphere.
    assert np.abs(result.normalised.mean(axis=0)).max() < 1e-4
    assert np.linalg.norm(result.normalised, axis=1).max() < 1.05
    # A building: ground at 0, roof tops near the dataset's ridge height, on the footprint.
    heights = result.points[:, 2]
    assert np.percentile(heights, 2) < 15 and 120 < np.percentile(heights, 99.5) < 170
