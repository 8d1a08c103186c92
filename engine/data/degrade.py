"""Degradations of an aerial photo that model the sensors users bring (numpy and OpenCV, no torch).

Each takes and returns an RGB uint8 image (H, W, 3) at its size, so that a
degraded crop letterboxes as the original does. They model what differs
between the RoofGraphDataset's nadir RGB aerial crops and real inputs:

- ``coarsen``: a coarser ground sampling distance. The sensor's blur (a
  Gaussian point-spread function about half a coarse pixel wide), sampling
  at ``factor`` times the pixel size, then the letterbox's bilinear
  upsampling back to the crop's size.
- ``band_mix_grey``: a panchromatic band, a weighted mix of the colour
  bands (sensors weigh them differently).
- ``high_bit_depth``: an 11-, 12- or 16-bit image read through the same
  per-band percentile stretch as inference (engine.core.imaging.to_rgb8).
- ``jpeg``: web-map screenshots and exported tiles.
- ``haze``: atmospheric veiling light, a blend toward a bright colour.
- ``colour_cast``: white balance and sensor response, a gain per band.

``random_degradation`` draws a chain of them for training.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..core.imaging import to_rgb8


def coarsen(image: np.ndarray, factor: float) -> np.ndarray:
    """The image as a sensor ``factor`` times coarser sees it, brought back to its size."""
    if factor <= 1.0:
        return image
    height, width = image.shape[:2]
    sigma = 0.5 * factor  # a coarse pixel's point-spread function, in fine pixels
    blurred = cv2.GaussianBlur(image, (0, 0), sigmaX=sigma, sigmaY=sigma)
    small = cv2.resize(blurred, (max(1, round(width / factor)), max(1, round(height / factor))),
                       interpolation=cv2.INTER_AREA)
    return cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)


def band_mix_grey(image: np.ndarray, weights) -> np.ndarray:
    """One band, ``weights`` (3, summing to about 1) of red, green and blue, repeated into grey RGB."""
    weights = np.asarray(weights, np.float32) / max(float(np.sum(weights)), 1e-6)
    grey = np.clip(image.astype(np.float32) @ weights, 0, 255).round().astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def high_bit_depth(image: np.ndarray, bits: int, offset_share: float = 0.05, range_share: float = 0.6) -> np.ndarray:
    """The image as a ``bits``-bit sensor records it (an offset and part of the range used, as raw
    satellite counts are), then read back to 8 bits by inference's stretch."""
    top = 2 ** bits - 1
    counts = offset_share * top + image.astype(np.float64) / 255.0 * range_share * top
    bands = np.moveaxis(np.clip(counts, 0, top).astype(np.uint16), -1, 0)
    return to_rgb8(bands)


def jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    ok, encoded = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    return np.ascontiguousarray(cv2.imdecode(encoded, cv2.IMREAD_COLOR)[..., ::-1])


def haze(image: np.ndarray, amount: float, colour=(200, 205, 215)) -> np.ndarray:
    """A blend of ``amount`` (0..1) toward the veiling light's ``colour``."""
    blended = image.astype(np.float32) * (1.0 - amount) + np.asarray(colour, np.float32) * amount
    return np.clip(blended, 0, 255).round().astype(np.uint8)


def colour_cast(image: np.ndarray, gains) -> np.ndarray:
    return np.clip(image.astype(np.float32) * np.asarray(gains, np.float32), 0, 255).round().astype(np.uint8)


def random_degradation(image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random chain of the degradations above: each applied with its own probability, in the order a
    sensor and its processing apply them (optics, then bands, then encoding)."""
    if rng.random() < 0.4:
        image = coarsen(image, float(rng.uniform(1.5, 7.0)))
    if rng.random() < 0.2:
        image = haze(image, float(rng.uniform(0.1, 0.45)))
    if rng.random() < 0.3:
        image = colour_cast(image, rng.uniform(0.75, 1.25, size=3))
    if rng.random() < 0.2:
        image = band_mix_grey(image, rng.dirichlet((2.0, 2.0, 2.0)))
    if rng.random() < 0.15:
        image = high_bit_depth(image, int(rng.choice((11, 12, 16))), float(rng.uniform(0.0, 0.2)),
                               float(rng.uniform(0.2, 0.8)))
    if rng.random() < 0.3:
        image = jpeg(image, int(rng.integers(20, 90)))
    return image
