"""The one camera model shared by data preparation, training and inference.

The camera looks straight down (-z) on the normalised building frame
(x east, y north, z up); its rotation is fixed and only its translation
``t = (tx, ty, tz)`` is free, as in AIM2PC's Algorithm 1. Image pixels have x
right, y down, origin top-left, on an ``IMAGE_SIZE`` square.

- perspective:  u = C + F (x - tx) / (tz - z),   v = C - F (y - ty) / (tz - z)
- orthographic: u = C + (F / tz) (x - tx),       v = C - (F / tz) (y - ty)

The orthographic camera keeps the same three parameters: ``tz`` sets its
magnification (F / tz pixels per unit), so one fitting routine serves both.
Depth along the viewing ray is ``tz - z`` for both.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

IMAGE_SIZE = 224

PRINCIPAL = IMAGE_SIZE / 2.0

FOCAL = 224.0  # pixels; a half field of view of atan(0.5) = 26.6 degrees

CAMERA_MODELS = ("orthographic", "perspective")


@dataclass(frozen=True)
class Letterbox:
    """How a source crop of ``width`` x ``height`` sits in the square image.

    A source pixel coordinate (col, row) maps to ``(scale * col + offset_x,
    scale * row + offset_y)`` in the letterboxed image.
    """

    width: int
    height: int
    size: int = IMAGE_SIZE

    @property
    def scale(self) -> float:
        return self.size / max(self.width, self.height)

    @property
    def inner_size(self) -> tuple[int, int]:
        """Width and height in pixels of the scaled crop inside the square."""
        return (max(1, round(self.scale * self.width)), max(1, round(self.scale * self.height)))

    @property
    def offset_x(self) -> int:
        return (self.size - self.inner_size[0]) // 2

    @property
    def offset_y(self) -> int:
        return (self.size - self.inner_size[1]) // 2

    def to_square(self, col, row):
        return self.scale * np.asarray(col) + self.offset_x, self.scale * np.asarray(row) + self.offset_y

    def to_source(self, u, v):
        return (np.asarray(u) - self.offset_x) / self.scale, (np.asarray(v) - self.offset_y) / self.scale



def frame_camera(letterbox: Letterbox, centroid, radius: float) -> np.ndarray:
    """The orthographic camera that maps a normalised frame exactly onto its letterboxed image.

    ``centroid`` (building frame, source pixels) and ``radius`` define the
    normalised frame: p_normalised = (p_building - centroid) / radius, with the
    building frame x = column, y = -row. Everything here is known at inference
    time, so training and use see the same camera.
    """
    k = letterbox.scale
    gain = k * radius
    tz = FOCAL / gain
    tx = (PRINCIPAL - k * centroid[0] - letterbox.offset_x) / gain
    ty = (letterbox.offset_y - k * centroid[1] - PRINCIPAL) / gain
    return np.array([tx, ty, tz], dtype=np.float64)
