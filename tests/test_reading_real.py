"""engine.roof.reading on real photos with the shipped roof network: the probability averaged over the square's
symmetries, and the second read kept only where it earns its place (bench.results.real_crops measures both)."""

import numpy as np
import pytest
import torch

from helpers import EXAMPLE_IMAGE, REPO
from engine.core.imaging import letterbox_image, read_image
from engine.nets.checkpoints import load_roofnet
from engine.roof.reading import DIHEDRAL, building_probabilities, centre_buildings, turned, turned_back

REALWORLD = REPO.parent / "shared" / "realworld"
IDENTITY = ((0, False),)


@pytest.fixture(scope="module")
def roofnet():
    return load_roofnet(None)


def dihedral_symmetric(square: np.ndarray) -> np.ndarray:
    """A photo that every symmetry of the square leaves unchanged: the top-left quadrant of ``square``, mirrored
    across its diagonal, then into the other three quadrants."""
    half = square.shape[0] // 2
    quadrant = square[:half, :half]
    upper = np.triu(np.ones((half, half), bool))[..., None]
    quadrant = np.where(upper, quadrant, quadrant.transpose(1, 0, 2))
    top = np.concatenate([quadrant, quadrant[:, ::-1]], axis=1)
    return np.ascontiguousarray(np.concatenate([top, top[::-1]], axis=0))


def test_the_averaged_probability_of_a_symmetric_photo_is_the_plain_one_under_its_symmetries(roofnet):
    square = dihedral_symmetric(letterbox_image(read_image(EXAMPLE_IMAGE))[0])
    for symmetry in DIHEDRAL:  # symmetric by construction
        assert np.array_equal(turned(torch.from_numpy(square).permute(2, 0, 1), symmetry).permute(1, 2, 0).numpy(),
                              square)
    plain = torch.from_numpy(building_probabilities(roofnet, [square], symmetries=IDENTITY)[0])
    expected = sum(turned_back(plain, symmetry) for symmetry in DIHEDRAL) / len(DIHEDRAL)
    averaged = building_probabilities(roofnet, [square])[0]
    assert np.abs(averaged - expected.numpy()).max() < 1e-4
    assert np.abs(plain.numpy() - expected.numpy()).max() > 1e-3  # the network alone is not symmetric: it averages


def test_the_averaged_probability_turns_with_the_photo(roofnet):
    """A turned and mirrored photo's averaged probability is the photo's, turned and mirrored: each read is
    turned back the right way (a wrong inverse would pass the symmetric photo above, not this)."""
    square = letterbox_image(read_image(EXAMPLE_IMAGE))[0]
    for symmetry in ((1, False), (1, True), (2, True)):
        moved = turned(torch.from_numpy(square).permute(2, 0, 1), symmetry).permute(1, 2, 0).numpy()
        original, turned_read = building_probabilities(roofnet, [np.ascontiguousarray(square), moved])
        assert np.abs(turned(torch.from_numpy(original), symmetry).numpy() - turned_read).max() < 1e-4


def realworld_crop(folder: str, name: str):
    """The centred crop of one ../shared/realworld house as bench.results.real_crops cuts it, and its truth."""
    from bench.results.real_crops import realworld_houses

    if not (REALWORLD / folder / "buildings.json").is_file():
        pytest.skip(f"../shared/realworld/{folder} is not beside this checkout")
    (house,) = [house for house in realworld_houses(REALWORLD / folder) if house[1] == name]
    return house[3]


@pytest.mark.parametrize("folder, name, first_read, second_read", [
    ("ign_montpellier", "b01", 0.386, 0.517),  # the first read finds part of the house: the zoomed read is kept
    ("ign_bresse", "b01", 0.764, 0.671),  # the first read finds it: the zoomed one, less sure, is not kept
])
def test_a_real_house_keeps_the_better_of_its_two_reads(roofnet, folder, name, first_read, second_read):
    """Both reads' IoUs (bench.results.real_crops's crops, the averaged probability) are the measured ones; the
    reading keeps the second only where the network is at least as sure of it."""
    image, truth = realworld_crop(folder, name)
    found = centre_buildings(roofnet, [image], strict=False)[0].mask
    score = (found & truth).sum() / (found | truth).sum()
    assert score >= max(first_read, second_read) - 0.02


def test_training_houses_are_cut_as_users_cut_them():
    """engine.training.user_crops (train-roof --real-user-crops): per house of a training source four crops, its
    centred and off-centre windows in colour and as a 16-bit band, each truth the one house (whole in the centred)."""
    import cv2

    from engine.training.user_crops import OFF_CENTRE, WINDOW_FACTORS, user_crops

    root = REPO.parent / "shared" / "realworld-train"
    if not (root / "index.csv").is_file():
        pytest.skip("../shared/realworld-train is not beside this checkout")
    crops = user_crops(root, ["massachusetts-1m-nrcan"], seed=0)
    assert crops and len(crops) % 4 == 0
    for house in range(0, len(crops), 4):
        (_, centred, truth), (_, centred_band, same_truth), (_, off, off_truth), (_, off_band, _) = crops[house:house + 4]
        assert np.array_equal(truth, same_truth) and centred.shape[:2] == truth.shape
        assert cv2.connectedComponents(truth.astype(np.uint8), connectivity=8)[0] == 2  # one house, neighbours out
        rows, cols = np.nonzero(truth)
        side = truth.shape[0]
        assert abs((rows.min() + rows.max() + 1) / 2 - side / 2) <= 1 and abs((cols.min() + cols.max() + 1) / 2
                                                                            - side / 2) <= 1
        extent = max(np.ptp(rows), np.ptp(cols)) + 1
        assert WINDOW_FACTORS[0] * extent - 1 <= side <= WINDOW_FACTORS[1] * extent + 1
        rows, cols = np.nonzero(off_truth)
        assert 0 < off_truth.sum() <= truth.sum()  # the window may cut the house: its truth is what it shows
        shift = np.hypot((rows.min() + rows.max() + 1) / 2 - side / 2, (cols.min() + cols.max() + 1) / 2 - side / 2)
        assert shift <= OFF_CENTRE * side + 1
        for band in (centred_band, off_band):  # one band stretched back to grey, not the colour photo
            assert np.array_equal(band[..., 0], band[..., 1]) and np.array_equal(band[..., 0], band[..., 2])
        assert not np.array_equal(centred_band, centred) and centred.std(axis=2).mean() > 1
