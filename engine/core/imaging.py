"""Images: reading any 8- or 16-bit file as RGB, letterboxing, and the masked Sobel map."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import EngineError
from .camera import IMAGE_SIZE, Letterbox


def read_pixels(path, flags, what: str, missing_fix: str, unreadable_fix: str) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise EngineError(f"{what} not found: {path} ({missing_fix})")
    try:
        pixels = cv2.imread(str(path), flags)
    except cv2.error:  # OpenCV refuses images over its size limit (2**30 pixels) by raising
        raise EngineError(f"cannot read {what} {path}: it is larger than 2**30 pixels (crop or scale it down)") from None
    if pixels is None or pixels.size == 0:
        raise EngineError(f"cannot read {what} {path}: {unreadable_fix}")
    return pixels



STRETCH_PERCENTILES = (2.0, 98.0)



def read_image(path) -> np.ndarray:
    """An RGB uint8 image (H, W, 3), or an EngineError naming the file.

    8- or 16-bit, 1, 3 or 4 bands, made 8-bit RGB by :func:`to_rgb8`.
    """
    image = read_pixels(path, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_ANYCOLOR, "image",
                  "give the path of an existing JPEG or PNG", "not a readable JPEG or PNG (re-export it)")
    bands = image[None] if image.ndim == 2 else np.moveaxis(image, -1, 0)[[2, 1, 0]]  # OpenCV's BGR
    return to_rgb8(bands)



def to_rgb8(bands: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Bands (B, H, W) of any integer or float type -> (H, W, 3) uint8, by one rule.

    8-bit bands are kept; wider ones are stretched per band from their 2nd to
    their 98th percentile (over ``valid`` pixels) onto 0..255, as GIS viewers do
    by default; one band is repeated into grey RGB; of four bands the first
    three are taken as red, green and blue (the fourth is alpha or near-infrared).
    """
    if bands.ndim != 3 or bands.shape[0] not in (1, 2, 3, 4):
        raise EngineError(f"an image needs 1, 3 or 4 bands, not {bands.shape[0] if bands.ndim == 3 else '?'}")
    chosen = bands[:1].repeat(3, axis=0) if bands.shape[0] < 3 else bands[:3]
    if chosen.dtype == np.uint8:
        return np.ascontiguousarray(np.moveaxis(chosen, 0, -1))
    out = np.empty(chosen.shape[1:] + (3,), np.uint8)
    for index, band in enumerate(chosen.astype(np.float64)):
        band = np.where(np.isfinite(band), band, np.nan)  # NaN and infinity (float no-data): black
        sample = band[valid] if valid is not None and valid.any() else band.ravel()
        sample = sample[np.isfinite(sample)]
        low, high = np.percentile(sample, STRETCH_PERCENTILES) if sample.size else (0.0, 0.0)
        band = np.nan_to_num(band, nan=low)
        scale = 255.0 / (high - low) if high > low else 0.0
        out[..., index] = np.clip((band - low) * scale, 0, 255).round().astype(np.uint8)
    return out



def letterbox_image(image: np.ndarray, size: int = IMAGE_SIZE, interpolation=cv2.INTER_AREA):
    """Scale an image to fit ``size`` x ``size`` and pad it (no stretching); returns it and its Letterbox."""
    box = Letterbox(width=image.shape[1], height=image.shape[0], size=size)
    w, h = box.inner_size
    if interpolation == cv2.INTER_AREA and box.scale > 1.0:
        interpolation = cv2.INTER_LINEAR
    inner = cv2.resize(image, (w, h), interpolation=interpolation)
    out = np.zeros((size, size) + image.shape[2:], dtype=image.dtype)
    out[box.offset_y:box.offset_y + h, box.offset_x:box.offset_x + w] = inner
    return out, box



def unletterbox(square: np.ndarray, box: Letterbox) -> np.ndarray:
    """A letterboxed raster (S, S) back at its source crop's resolution (H, W), float32, bilinear."""
    w, h = box.inner_size
    inner = square[box.offset_y:box.offset_y + h, box.offset_x:box.offset_x + w].astype(np.float32)
    return cv2.resize(inner, (box.width, box.height), interpolation=cv2.INTER_LINEAR)



def letterbox_mask(mask: np.ndarray, size: int = IMAGE_SIZE) -> np.ndarray:
    square, _ = letterbox_image(mask.astype(np.float32), size, cv2.INTER_AREA)
    return square >= 0.5



def masked_sobel(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Sobel gradient magnitude of the mask-isolated grey image, scaled to [0, 1] (AIM2PC's edge map)."""
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0
    grey = grey * mask.astype(np.float32)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    magnitude = np.sqrt(gx * gx + gy * gy)
    peak = float(magnitude.max())
    return magnitude / peak if peak > 0 else magnitude


def square_crop(image: np.ndarray, top: int, left: int, side: int) -> np.ndarray:
    """The ``side`` x ``side`` square of ``image`` from (top, left), zero where it leaves the image."""
    out = np.zeros((side, side) + image.shape[2:], image.dtype)
    rows = slice(max(0, top), min(image.shape[0], top + side))
    cols = slice(max(0, left), min(image.shape[1], left + side))
    if rows.start < rows.stop and cols.start < cols.stop:
        out[rows.start - top:rows.stop - top, cols.start - left:cols.stop - left] = image[rows, cols]
    return out


def framed_square(top: float, left: float, height: float, width: float, margin: float) -> tuple[int, int, int]:
    """The square (top, left, side) centred on a bounding box, ``margin`` of its larger side on each side."""
    side = max(1, int(round(max(height, width) * (1 + 2 * margin))))
    return int(round(top + (height - side) / 2)), int(round(left + (width - side) / 2)), side
