"""Single-house crops of real labelled tiles cut the way users call ``segment`` and ``reconstruct``.

A house (a labelled component of a tile, whole, of house size: ``house_labels``) is cut in a square window
WINDOW_FACTORS times its larger side, at its centre (``centred``) and with the centre moved by up to OFF_CENTRE of
the side (``off-centre``), the second also stored as one 16-bit band and read back as a file is
(``single_band_16bit``). The truth is the house alone, its neighbours left out. bench/results/real_crops.py
measures the reading on the held-out sources' houses so cut; ``user_crops`` cuts the other sources' for training.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..core.imaging import to_rgb8

# A window's side over the house's larger side, drawn uniformly: a house with a yard or a street around it.
WINDOW_FACTORS = (1.6, 2.6)
# The off-centre window's centre moves by up to this share of its side from the house's centre.
OFF_CENTRE = 0.2
# 16-bit storage of the off-centre crops: the grey value times a gain from GAINS plus an offset from OFFSETS.
GAINS, OFFSETS = (4.0, 200.0), (0.0, 5000.0)
# A labelled component of a tile is a house where its larger side is within HOUSE_SIDES_M (metres; where the
# source states no GSD, HOUSE_SIDES_PX pixels): smaller is a shed or a label's sliver, larger a block or merged
# neighbours.
HOUSE_SIDES_M = (6.0, 40.0)
HOUSE_SIDES_PX = (12, 120)


def house_labels(mask: np.ndarray, gsd: float | None) -> tuple[np.ndarray, list[int]]:
    """A tile's union mask as connected labels (8-connected) and the labels that are houses (HOUSE_SIDES_*)."""
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    low, high = (side / gsd for side in HOUSE_SIDES_M) if gsd else HOUSE_SIDES_PX
    return labels, [label for label in range(1, count)
                    if low <= max(stats[label, cv2.CC_STAT_WIDTH], stats[label, cv2.CC_STAT_HEIGHT]) <= high]


def single_band_16bit(image: np.ndarray, rng) -> np.ndarray:
    """An RGB uint8 crop stored as one 16-bit band and read back as a file is (grey RGB uint8)."""
    grey = image.astype(np.float64) @ rng.dirichlet((1.0, 1.0, 1.0))
    wide = grey * rng.uniform(*GAINS) + rng.uniform(*OFFSETS)
    return to_rgb8(np.clip(wide.round(), 0, 65535).astype(np.uint16)[None])


def house_windows(image, labels, numbers, rng, allow_outside=False):
    """(number, centred, off-centre, band seed) per house (label ``number`` of ``labels``), each window an
    (image, truth) pair in the image's colours, the seed that of its 16-bit band's draws (single_band_16bit); a
    house whose windows leave the image is skipped unless ``allow_outside``."""
    height, width = labels.shape
    for number in numbers:
        rows, cols = np.nonzero(labels == number)
        extent = max(np.ptp(rows), np.ptp(cols)) + 1
        side = int(round(extent * rng.uniform(*WINDOW_FACTORS)))
        angle, shift = rng.uniform(0, 2 * np.pi), rng.uniform(0, OFF_CENTRE) * side
        centre = ((rows.min() + rows.max() + 1) / 2, (cols.min() + cols.max() + 1) / 2)
        windows = []
        for dy, dx in ((0.0, 0.0), (shift * np.sin(angle), shift * np.cos(angle))):
            top, left = int(round(centre[0] + dy - side / 2)), int(round(centre[1] + dx - side / 2))
            inside = top >= 0 and left >= 0 and top + side <= height and left + side <= width
            if inside or allow_outside:  # a window that leaves the image is cut by its edge, as a user's would be
                rows_in = slice(max(0, top), min(height, top + side))
                cols_in = slice(max(0, left), min(width, left + side))
                windows.append((image[rows_in, cols_in], labels[rows_in, cols_in] == number))
        stored = int(rng.integers(2 ** 32))  # the 16-bit draws' seed, drawn for every house: a skip moves no other
        if len(windows) < 2:
            continue
        yield number, windows[0], windows[1], stored


def user_crops(root, sources, seed: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(source, crop uint8 (H, W, 3), truth bool (H, W)) per house of ``sources``' tiles (windows inside the
    tile): its centred and its off-centre window, each as the source has it and as a 16-bit band."""
    from ..data.realworld import tiles

    crops = []
    for tile, (source, image, mask, gsd) in enumerate(tiles(root, sources)):
        labels, numbers = house_labels(mask, gsd)
        rng = np.random.default_rng([seed, tile])
        for _, (centred, truth), (off, off_truth), band_seed in house_windows(image, labels, numbers, rng):
            band_rng = np.random.default_rng(band_seed)
            crops += [(source, centred, truth), (source, single_band_16bit(centred, band_rng), truth),
                      (source, off, off_truth), (source, single_band_16bit(off, band_rng), off_truth)]
    return crops
