"""engine.data.realworld: building-centred crops of the real tiles in ../shared/realworld-train, negative crops of
them, and generated images with no building."""
import cv2
import numpy as np
import pytest

from helpers import REPO
from engine.data.realworld import (HELD_OUT_SOURCES, NEGATIVE_CLEARANCE, SYNTHETIC_KINDS, building_crops,
                                   negative_crops, synthetic_negatives)
from engine.errors import EngineError
from engine.settings import MARGIN_SHARE

REALWORLD = REPO.parent / "shared" / "realworld-train"


@pytest.fixture(scope="module")
def realworld():
    if not (REALWORLD / "index.csv").is_file():
        pytest.skip("../shared/realworld-train is not beside this checkout")
    return REALWORLD


def test_building_crops_frame_one_whole_building_each(realworld):
    crops = building_crops(realworld, ["whu-aerial-christchurch"])
    assert len(crops) > 20
    for source, crop, mask in crops:
        assert source == "whu-aerial-christchurch" and crop.dtype == np.uint8
        assert crop.shape == mask.shape + (3,) and crop.shape[0] == crop.shape[1]
        rows, cols = np.nonzero(mask)
        larger = max(np.ptp(rows), np.ptp(cols)) + 1
        assert larger * (1 + 2 * MARGIN_SHARE) == pytest.approx(crop.shape[0], abs=1)  # the training framing
        # centred, and one component: the neighbours are not in the target
        assert abs((rows.min() + rows.max() + 1) / 2 - crop.shape[0] / 2) <= 1
        assert abs((cols.min() + cols.max() + 1) / 2 - crop.shape[1] / 2) <= 1
        assert cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)[0] == 2


def test_negative_crops_have_no_building_near_their_centre_and_repeat_with_their_seed(realworld):
    first = negative_crops(realworld, HELD_OUT_SOURCES, 6, seed=3)
    again = negative_crops(realworld, HELD_OUT_SOURCES, 6, seed=3)
    assert [s for s, _ in first] == [s for s, _ in again]
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(first, again))
    assert {s for s, _ in first} <= set(HELD_OUT_SOURCES)
    assert all(c.shape[0] == c.shape[1] >= 64 for _, c in first)
    with pytest.raises(EngineError, match="no source named nowhere"):
        negative_crops(realworld, ["nowhere"], 1, seed=0)
    assert NEGATIVE_CLEARANCE > 0.12  # beyond the roof reading's centre tolerance


def test_synthetic_negatives_cover_every_kind_and_repeat_with_their_seed():
    images = synthetic_negatives(10, seed=1, size=96)
    assert [kind for kind, _ in images[:5]] == list(SYNTHETIC_KINDS)
    assert all(image.shape == (96, 96, 3) and image.dtype == np.uint8 for _, image in images)
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(images, synthetic_negatives(10, seed=1, size=96)))
    assert not np.array_equal(images[0][1], synthetic_negatives(1, seed=2, size=96)[0][1])
