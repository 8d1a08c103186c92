"""Images: reading any 8- or 16-bit file as RGB, letterboxing, and the masked Sobel map."""
from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from ..errors import EngineError
from .camera import IMAGE_SIZE, Letterbox


# The most pixels an image may have unless the user allows more (AIM2PC_MAX_PIXELS). Reading an 8-bit RGB
# orthophoto peaks at 7.6 bytes a pixel (measured: read_orthophoto on a 6,000 x 6,000 GeoTIFF, peak resident
# memory), so 20,000 x 20,000 (4.0e8 pixels, 3 GB) is read and 30,000 x 30,000 (9.0e8, 6.9 GB beside the workers'
# 320 MB each) is refused; a 16-bit one peaks at 30 bytes a pixel (to_rgb8's float band), 12 GB at 20,000.
MAX_PIXELS = 500_000_000
MAX_PIXELS_VARIABLE = "AIM2PC_MAX_PIXELS"


def pixel_budget() -> int:
    """MAX_PIXELS, or the number the environment's AIM2PC_MAX_PIXELS gives (EngineError if it is not one)."""
    text = os.environ.get(MAX_PIXELS_VARIABLE)
    if text is None:
        return MAX_PIXELS
    try:
        budget = int(text)
    except ValueError:
        budget = 0
    if budget < 1:
        raise EngineError(f"{MAX_PIXELS_VARIABLE}={text!r} is not a positive whole number of pixels: set it to "
                          f"one (e.g. {MAX_PIXELS * 2}) or unset it")
    return budget


def check_pixel_budget(width: int, height: int, what: str, path) -> None:
    """EngineError for an image of more pixels than the budget, before any of them is read."""
    budget = pixel_budget()
    if width * height > budget:
        raise EngineError(f"{what} {path} is {width:,} x {height:,} pixels, over the limit of {budget:,}: crop it or "
                          f"scale it down, or raise the limit with --max-pixels {width * height} (in the environment: "
                          f"{MAX_PIXELS_VARIABLE}) (an 8-bit image needs about {width * height * 8 / 1e9:.0f} GB of "
                          f"memory)")


def tiff_size(file, head: bytes) -> tuple[int, int] | None:
    """(width, height) from a TIFF's (or BigTIFF's) first directory: its ImageWidth and ImageLength tags."""
    order = "little" if head[:2] == b"II" else "big"
    big = int.from_bytes(head[2:4], order) == 43
    number = lambda data: int.from_bytes(data, order)  # noqa: E731 - the file's byte order, once
    file.seek(number(head[8:16]) if big else number(head[4:8]))
    count_size, entry_size, value_at = (8, 20, 12) if big else (2, 12, 8)
    count = number(file.read(count_size))
    found = {}
    for _ in range(min(count, 4096)):
        entry = file.read(entry_size)
        if len(entry) < entry_size:
            return None
        tag, kind = number(entry[:2]), number(entry[2:4])
        if tag in (256, 257):  # ImageWidth, ImageLength: SHORT (3) or LONG (4), or BigTIFF's LONG8 (16)
            width = {3: 2, 4: 4, 16: 8}.get(kind)
            if width is None:
                return None
            found[tag] = number(entry[value_at:value_at + width])
    return (found[256], found[257]) if len(found) == 2 else None


def header_size(path) -> tuple[int, int] | None:
    """(width, height) from a PNG's, JPEG's or TIFF's header, without decoding it; None for another format."""
    with open(path, "rb") as file:
        head = file.read(24)
        if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR":
            return int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        if head[:4] in (b"II*\0", b"MM\0*", b"II+\0", b"MM\0+"):
            return tiff_size(file, head)
        if not head.startswith(b"\xff\xd8"):
            return None
        file.seek(2)
        while True:  # JPEG segments until the start of frame, which holds the size
            marker = file.read(4)
            if len(marker) < 4 or marker[0] != 0xFF:
                return None
            kind, length = marker[1], int.from_bytes(marker[2:4], "big")
            if 0xC0 <= kind <= 0xCF and kind not in (0xC4, 0xC8, 0xCC):  # SOFn; C4, C8 and CC are not frames
                frame = file.read(5)
                return (int.from_bytes(frame[3:5], "big"), int.from_bytes(frame[1:3], "big")) if len(frame) == 5 \
                    else None
            file.seek(length - 2, os.SEEK_CUR)


def read_pixels(path, flags, what: str, missing_fix: str, unreadable_fix: str) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise EngineError(f"{what} not found: {path} ({missing_fix})")
    size = header_size(path)
    if size is not None:
        check_pixel_budget(*size, what, path)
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
    for index in range(3):  # a band at a time, in place: a large 16-bit image holds one float copy, not six
        band = chosen[index].astype(np.float64)
        if chosen.dtype.kind == "f":
            band[~np.isfinite(band)] = np.nan  # NaN and infinity (float no-data): black
        sample = band[valid] if valid is not None and valid.any() else band.ravel()
        if chosen.dtype.kind == "f":
            sample = sample[np.isfinite(sample)]
        low, high = np.percentile(sample, STRETCH_PERCENTILES) if sample.size else (0.0, 0.0)
        del sample
        np.nan_to_num(band, copy=False, nan=low)
        scale = 255.0 / (high - low) if high > low else 0.0
        band -= low
        band *= scale
        np.clip(band, 0, 255, out=band)
        out[..., index] = np.round(band, out=band)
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
