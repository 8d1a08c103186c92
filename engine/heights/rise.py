"""The roof's pitch and rise in metres, read from its shading: the pitch that makes its faces as bright as they are.

A roof face of pitch p whose downhill side looks toward azimuth f, under a sun at azimuth a and elevation e,
takes the sun's direct light in proportion to cos(p) sin(e) + sin(p) cos(e) cos(f - a) (its normal against
the sun's direction, nothing below zero) and the sky's, about the same on every face (``SKY_SHARE``). The roof
network's ``downhill`` field tells each roof pixel's f; the faces' brightness (linear luminance, its median
per 30 degrees of f - a) is fitted by one pitch and one brightness, since a roof's faces share their material
and most roofs one pitch. The rise in metres is then the pitch against the network's height field: the field
climbs from 0 at the eaves to 1 at the ridge, so its steepness per metre is tan(pitch) / rise.

What it cannot tell: a roof of one plane (a shed, a flat roof) shows one brightness, whatever its pitch, and
reads as flat; a mansard's steep skirt is not in the network's field (it learned the dataset's roofs). The
learned height correction (``engine.heights.correction``) takes the reading as an input with the others,
and learned where to trust it; on its own it is measured in docs/results.md (heights, the roof's shading).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import EngineError

PITCHES_DEG = np.arange(0.0, 70.5, 1.0)
SLOPED = 0.5  # a downhill field this long (of 1) marks a sloped roof pixel
FACE_BIN_DEG = 30.0  # faces are told apart by their downhill azimuth to this width
MIN_FACE_PIXELS = 20  # of the network's square: fewer make no face
# The light a roof face gets besides the sun's direct light, as a share of what a flat face gets from the sun:
# the sky's, and the gloss of the roof's material. Chosen on a separate generated set (run seed 46, 150
# buildings; bench/experiments/roof_rise.py): shares of 0.1, 0.15, 0.2, 0.25, 0.3 and 0.35 gave its gables',
# hips' and pyramids' rise RMSE 0.93, 0.86, 0.82, 0.79, 0.83 and 0.89 m (the default rule's: 1.19 m).
SKY_SHARE = 0.25
ERODE_PX = 2  # of the square: the outline's pixels mix the roof with walls and ground
MIN_ROOF_PIXELS = 64  # of the crop: a smaller footprint, letterboxed to the network's square, is a blur


@dataclass(frozen=True)
class RoofFields:
    """What the rise reader needs of a building, on the roof network's letterboxed square."""

    luminance: np.ndarray  # (S, S) linear luminance, 0..1
    mask: np.ndarray  # (S, S) bool, the footprint
    downhill: np.ndarray  # (2, S, S) the network's downhill direction (d column, d row)
    relative: np.ndarray  # (S, S) the network's height field, 0 at the eaves, 1 at the ridge
    metres_per_pixel: float  # of the square


@dataclass(frozen=True)
class RiseReading:
    """The roof's rise above its eaves (metres) and pitch (degrees) that its shading shows; ``reason`` when
    it shows none (both None)."""

    rise_m: float | None
    pitch_deg: float | None = None
    reason: str | None = None
    sloped_share: float = 0.0  # of the roof (its outline eroded) that the network sees sloped
    contrast: float = 0.0  # the faces' brightest less darkest over their mean: 0 for one plane's one brightness


def linear_luminance(rgb: np.ndarray) -> np.ndarray:
    """sRGB (uint8) to linear luminance (0..1): light adds up in linear values, not in coded ones."""
    values = np.asarray(rgb, np.float32)[..., :3] / 255.0
    linear = np.where(values <= 0.04045, values / 12.92, ((values + 0.055) / 1.055) ** 2.4)
    return linear @ np.array([0.2126, 0.7152, 0.0722], np.float32)


def roof_fields(rgb, mask, gsd: float, roofnet) -> RoofFields:
    """The roof network's reading (``roofnet``, on its own device) of the building in
    a crop (RGB uint8, its footprint mask, metres per pixel), framed as the network was trained: a square
    ``MARGIN_SHARE`` wider than the footprint, the footprint given."""
    import torch

    from ..core.imaging import framed_square, letterbox_image, letterbox_mask, square_crop
    from ..nets.roofnet import image_batch, network_inputs
    from ..settings import MARGIN_SHARE

    if roofnet is None:
        raise EngineError("reading the roof's shading needs the roof network: pass the pipeline's (roofnet=)")
    device = next(roofnet.parameters()).device
    mask = np.asarray(mask).astype(bool)
    rows, cols = np.nonzero(mask)
    top, left, side = framed_square(rows.min(), cols.min(), np.ptp(rows) + 1, np.ptp(cols) + 1, MARGIN_SHARE)
    square, box = letterbox_image(square_crop(np.asarray(rgb)[..., :3], top, left, side))
    square_mask = letterbox_mask(square_crop(mask, top, left, side))
    with torch.no_grad():
        outputs = roofnet(network_inputs(image_batch([square]).to(device),
                                         torch.from_numpy(square_mask[None, None].astype(np.float32)).to(device),
                                         roofnet.config.resolution))
    return RoofFields(linear_luminance(square), square_mask, outputs["downhill"][0].cpu().numpy(),
                      outputs["relative_height"][0, 0].cpu().numpy(), gsd * side / box.size)


def fields_from_reading(crop, reading, letterbox, gsd: float) -> RoofFields:
    """The rise reader's fields from the reconstruction's own roof network reading (an
    ``engine.roof.reading.RoofReading`` of ``crop``, letterboxed by ``letterbox``; ``gsd``: the crop's metres per
    pixel), so that the network runs once per building."""
    from ..core.imaging import letterbox_image

    square, _ = letterbox_image(np.asarray(crop)[..., :3], letterbox.size)
    return RoofFields(linear_luminance(square), reading.square_mask, reading.downhill, reading.relative,
                      gsd / letterbox.scale)


def direct_light(pitch_rad: np.ndarray, relative_azimuth_rad: np.ndarray, elevation_rad: float) -> np.ndarray:
    """The sun's direct light on a face of a pitch whose downhill looks ``relative_azimuth`` off the sun's."""
    return np.maximum(np.cos(pitch_rad) * math.sin(elevation_rad) +
                      np.sin(pitch_rad) * math.cos(elevation_rad) * np.cos(relative_azimuth_rad), 0.0)


def faces(fields: RoofFields, sun_azimuth_deg: float) -> tuple:
    """The roof's faces as the network's downhill field tells them: per FACE_BIN_DEG of downhill azimuth off
    the sun's, its centre (radians), median linear luminance and pixel count, of those of MIN_FACE_PIXELS; the
    sloped pixels and their share of the roof."""
    inner = cv2.erode(fields.mask.astype(np.uint8), np.ones((2 * ERODE_PX + 1,) * 2, np.uint8)) > 0
    dcol, drow = fields.downhill
    sloped = inner & (np.hypot(dcol, drow) > SLOPED)
    azimuth = np.degrees(np.arctan2(dcol, -drow))  # downhill's, clockwise from north (image up)
    bins = (((azimuth - sun_azimuth_deg + FACE_BIN_DEG / 2) % 360.0) // FACE_BIN_DEG).astype(int)[sloped]
    luminance = fields.luminance[sloped]
    centres, brightness, counts = [], [], []
    for index in range(int(round(360 / FACE_BIN_DEG))):
        chosen = bins == index
        if chosen.sum() >= MIN_FACE_PIXELS:
            centres.append(math.radians(index * FACE_BIN_DEG))
            brightness.append(float(np.median(luminance[chosen])))
            counts.append(int(chosen.sum()))
    return np.array(centres), np.array(brightness), np.array(counts, float), sloped, sloped.sum() / max(inner.sum(), 1)


def read_rise(fields: RoofFields, sun, sky_share: float = SKY_SHARE) -> RiseReading:
    """The rise and pitch that the roof's shading shows under ``sun`` (an ``engine.heights.shadows.Sun``), by the
    module's model; or why it shows none."""
    centres, brightness, counts, sloped, share = faces(fields, sun.azimuth_deg)
    if len(centres) < 2:
        return RiseReading(None, reason="the roof network sees fewer than two roof faces to compare",
                           sloped_share=share)
    elevation = math.radians(sun.elevation_deg)
    model = direct_light(np.radians(PITCHES_DEG)[:, None], centres[None], elevation) + sky_share * math.sin(elevation)
    weights = np.sqrt(counts)
    scale = (model * brightness * weights).sum(1) / (model * model * weights).sum(1)
    pitch = float(PITCHES_DEG[int(np.argmin(((scale[:, None] * model - brightness) ** 2 * weights).sum(1)))])
    grad_row, grad_col = np.gradient(fields.relative)
    steepness = float(np.median(np.hypot(grad_row, grad_col)[sloped])) / fields.metres_per_pixel  # per metre
    return RiseReading(math.tan(math.radians(pitch)) / max(steepness, 1e-3), pitch, None, share,
                       float(np.ptp(brightness) / max(brightness.mean(), 1e-6)))


def read_roof_rise(rgb, mask, gsd: float, sun, roofnet=None, fields: RoofFields | None = None) -> RiseReading:
    """:func:`read_rise` of a crop (RGB, grey or more bands, 8-bit or wider: brought to RGB uint8 as images are
    read, ``engine.core.imaging.to_rgb8``; the footprint's mask; metres per pixel) under a known sun; ``fields``:
    the roof network's reading of it already made (:func:`fields_from_reading`), else ``roofnet`` reads it."""
    from ..core.imaging import to_rgb8

    rgb = np.asarray(rgb)
    rgb = rgb[..., None] if rgb.ndim == 2 else rgb
    if rgb.dtype != np.uint8 or rgb.shape[-1] != 3:
        rgb = to_rgb8(np.moveaxis(rgb, -1, 0))
    pixels = int(np.asarray(mask).astype(bool).sum())
    if pixels < MIN_ROOF_PIXELS:
        return RiseReading(None, reason=f"the footprint covers {pixels} pixels of the crop, fewer than the "
                                        f"{MIN_ROOF_PIXELS} that show its faces")
    return read_rise(fields if fields is not None else roof_fields(rgb, mask, gsd, roofnet), sun)
