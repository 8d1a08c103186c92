"""Crops for the roof network from real labelled tiles of other imagery, and crops with no building.

The tiles are ``../shared/realworld-train`` (its ``index.csv``: one row per tile, ``source,image,...,mask,...,gsd_m``;
masks are the union of every building in the tile). ``building_crops`` frames each building the way the
RoofGraphDataset does (square around it, ``margin`` of its larger side each side, zero-padded), the target
being that building alone; ``negative_crops`` takes squares of the same tiles centred where no building is near;
``synthetic_negatives`` makes images that hold no building at all (noise, a flat colour, grass, a road, water).
Held out of training, for the robustness bench: ``HELD_OUT_SOURCES`` (whole sources, since tiles of one
source overlap).
"""
from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np

from ..core.camera import IMAGE_SIZE
from ..core.imaging import framed_square, read_image, read_pixels, square_crop
from ..errors import EngineError
from ..settings import MARGIN_SHARE

HELD_OUT_SOURCES = ("spacenet1-rio-wv2", "whu-aerial-christchurch", "oam-kampala-drone")
# A labelled component smaller than this (tile pixels) is a fragment or a label's sliver, not a building to frame.
MIN_BUILDING_PIXELS = 30
# A negative crop's centre has no labelled building pixel within this share of the crop's side: farther than
# the roof reading's centre tolerance (0.12 of the crop), so a network that reads the tile right finds none there.
NEGATIVE_CLEARANCE = 0.25
# Negative crops' sides (tile pixels), drawn uniformly: from a small house's crop to most of a tile.
NEGATIVE_SIDES = (64, 256)
SYNTHETIC_KINDS = ("noise", "uniform", "grass", "road", "water")


def source_names(root) -> list[str]:
    """The sources of ``root/index.csv``, in their first tile's order."""
    return list(dict.fromkeys(row["source"] for row in index_rows(root)))


def index_rows(root) -> list[dict]:
    index = Path(root) / "index.csv"
    if not index.is_file():
        raise EngineError(f"{index} not found: give the folder that holds realworld-train's index.csv")
    with open(index, newline="") as file:
        return list(csv.DictReader(file))


def tiles(root, sources=None):
    """(source, RGB uint8 image, bool union mask, gsd in metres or None) per tile of ``root/index.csv``,
    in its order; ``sources``: only those (default: all)."""
    root = Path(root)
    rows = index_rows(root)
    known = {row["source"] for row in rows}
    unknown = sorted(set(sources or ()) - known)
    if unknown:
        raise EngineError(f"{root}: no source named {', '.join(unknown)} (its sources: {', '.join(sorted(known))})")
    for row in rows:
        if sources is not None and row["source"] not in sources:
            continue
        image = read_image(root / row["image"])
        # not read_mask: a tile may hold no building at all (its mask then empty, which read_mask refuses)
        mask = read_pixels(root / row["mask"], cv2.IMREAD_GRAYSCALE, "mask", "restore realworld-train's masks",
                           "not a readable PNG (restore it)") > 127
        if mask.shape != image.shape[:2]:
            raise EngineError(f"{root / row['mask']} is {mask.shape[1]}x{mask.shape[0]}, its image "
                              f"{image.shape[1]}x{image.shape[0]}: restore the tile's mask")
        yield row["source"], image, mask, float(row["gsd_m"]) if row["gsd_m"] else None


def building_crops(root, sources=None, margin: float = MARGIN_SHARE, min_pixels: int = MIN_BUILDING_PIXELS):
    """(source, crop uint8 (S, S, 3), mask bool (S, S)) per building of the tiles: every connected component of a
    tile's mask with at least ``min_pixels`` that does not touch the tile's edge (one cut by it is not whole),
    framed with ``margin``; the mask is that component alone, its neighbours left out."""
    crops = []
    for source, image, mask, _ in tiles(root, sources):
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        height, width = mask.shape
        for label in range(1, count):
            left, top, w, h, area = stats[label]
            if area < min_pixels or left == 0 or top == 0 or left + w == width or top + h == height:
                continue
            top, left, side = framed_square(top, left, h, w, margin)
            crops.append((source, square_crop(image, top, left, side), square_crop(labels == label, top, left, side)))
    return crops


def negative_crops(root, sources, count: int, seed: int):
    """``count`` (source, crop uint8 (S, S, 3)) squares of the tiles centred on a pixel with no labelled
    building within NEGATIVE_CLEARANCE of the crop's side (buildings may stand nearer the edges: the
    surroundings), the tile drawn uniformly, then the side (NEGATIVE_SIDES, at most the tile's smaller side) and
    the centre, the crop inside the tile; the same ``seed`` gives the same crops. Labels are not exhaustive
    everywhere (OpenStreetMap
    sources), so a few crops may show an unlabelled building."""
    chosen = list(tiles(root, sources))
    if not chosen:
        raise EngineError(f"{root}: no tiles of {', '.join(sources) if sources else 'any source'}")
    rng = np.random.default_rng(seed)
    # the distance from each pixel to the nearest building pixel, per tile (0 on a building)
    clear = [cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5) for _, _, mask, _ in chosen]
    crops, tries = [], 0
    while len(crops) < count:
        tries += 1
        if tries > 100 * count:
            raise EngineError(f"{root}: found only {len(crops)} of {count} places without a building in "
                              f"{', '.join(sources) if sources else 'all sources'}: ask for fewer or add sources")
        index = int(rng.integers(len(chosen)))
        source, image, _, _ = chosen[index]
        low, high = NEGATIVE_SIDES
        side = int(rng.integers(low, max(low, min(high, *image.shape[:2])) + 1))
        # the whole crop inside the tile: no padding that a real photo would not have
        top, left = rng.integers(image.shape[0] - side + 1), rng.integers(image.shape[1] - side + 1)
        if clear[index][top + side // 2, left + side // 2] > NEGATIVE_CLEARANCE * side:
            crops.append((source, square_crop(image, top, left, side)))
    return crops


def smooth_noise(rng, size: int, scale: float) -> np.ndarray:
    """Gaussian noise blurred over ``scale`` pixels, normalised to zero mean and unit spread, (size, size)."""
    field = cv2.GaussianBlur(rng.standard_normal((size, size)).astype(np.float32), (0, 0), scale)
    return (field - field.mean()) / max(float(field.std()), 1e-6)


def synthetic_negative(kind: str, rng, size: int = IMAGE_SIZE) -> np.ndarray:
    """One generated RGB uint8 (size, size, 3) image of ``kind`` (SYNTHETIC_KINDS) with no building."""
    if kind == "noise":
        return rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    if kind == "uniform":
        return np.broadcast_to(rng.integers(0, 256, 3).astype(np.uint8), (size, size, 3)).copy()
    if kind == "grass":  # green with blotches and blades: noise filtered at two scales
        base = rng.uniform((50, 90, 30), (90, 140, 60))
        texture = 18 * smooth_noise(rng, size, size / 16) + 10 * smooth_noise(rng, size, 1.0)
        pixels = base + texture[..., None] * np.array([0.6, 1.0, 0.5])
    elif kind == "road":  # asphalt grey with lane stripes along a random direction
        grey = rng.uniform(70, 120)
        rows, cols = np.mgrid[0:size, 0:size]
        angle = rng.uniform(0, np.pi)
        across = cols * np.cos(angle) + rows * np.sin(angle)
        along = -cols * np.sin(angle) + rows * np.cos(angle)
        period = rng.uniform(size / 4, size / 2)
        stripes = (np.abs((across % period) - period / 2) < 2) & ((along % 24) < 14)
        pixels = grey + 6 * smooth_noise(rng, size, 1.0)[..., None] + 140 * stripes[..., None]
        pixels = np.repeat(pixels, 3, axis=2) if pixels.shape[2] == 1 else pixels
    elif kind == "water":  # smooth blue with faint ripples
        base = rng.uniform((20, 50, 80), (50, 90, 140))
        pixels = base + 6 * smooth_noise(rng, size, size / 8)[..., None] + 3 * smooth_noise(rng, size, 2.0)[..., None]
    else:
        raise EngineError(f"no synthetic negative kind {kind!r}: choose one of {', '.join(SYNTHETIC_KINDS)}")
    return np.clip(pixels, 0, 255).round().astype(np.uint8)


def synthetic_negatives(count: int, seed: int, size: int = IMAGE_SIZE):
    """``count`` (kind, RGB uint8 (size, size, 3)) generated images with no building, the kinds in turn
    (SYNTHETIC_KINDS); the same ``seed`` gives the same images."""
    rng = np.random.default_rng(seed)
    kinds = [SYNTHETIC_KINDS[i % len(SYNTHETIC_KINDS)] for i in range(count)]
    return [(kind, synthetic_negative(kind, rng, size)) for kind in kinds]
