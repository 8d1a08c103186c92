"""Camera fitting: AIM2PC's Algorithm 1 on the engine's one camera model.

The camera's rotation is fixed (it looks straight down, engine.core.camera); only
its translation ``t = (tx, ty, tz)`` is fitted, so that the bounding box of
the projected cloud matches the bounding box of the building's mask:

1. ``tz`` on the four-edge cost (left, right, top and bottom edges),
2. ``tx`` on the left/right cost,
3. ``ty`` on the top/bottom cost,

each a one-dimensional ``scipy.optimize.minimize(method="Powell")``, repeated
until one round improves the cost by less than ``tolerance`` (pixels squared)
or ``max_iterations`` rounds have run. Costs are sums of squared pixel
differences between box edges (squares, not absolute values, so that the
left/right and top/bottom costs have one minimum, at the centred box).

Boxes use pixel edges: a mask whose columns ``c0..c1`` are set spans
``[c0, c1 + 1)`` in camera coordinates, the convention of
engine.nets.projection.pixel_of (a point at ``u`` lies in pixel ``floor(u)``).

Inside the loop only the cloud's bounding box is needed, so it is computed
from the convex hull's vertices alone (the extremes of ``u`` and ``v`` lie on
the hull for both camera models: each is a linear or linear-fractional
function of the point). Rasterisation runs once, after the fit, for the
pixelwise mask IoU.

Fitted cameras use the ground truth, which inference never has
(CONVENTIONS.md): they measure how well the camera model explains the data;
training and inference use the camera rule of engine.roof.prior.BuildingPrior.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from scipy.optimize import minimize
from scipy.spatial import ConvexHull, QhullError

from ..core.camera import CAMERA_MODELS, FOCAL, IMAGE_SIZE, PRINCIPAL, frame_camera
from .projection import project_numpy
from ..errors import EngineError
from .projection import silhouette

__all__ = ["CameraFit", "fit_camera", "frame_camera", "mask_bbox", "projected_bbox", "bbox_iou",
           "cloud_silhouette", "mask_iou", "PASS_IOU", "SILHOUETTE_CLOSING"]

PASS_IOU = 0.93  # a fit "passes" when its bounding-box IoU reaches this

# Faithful silhouettes from a sampled cloud: splat radius 0 (each point marks
# exactly its own pixel, so the outline does not grow, unlike radius 1 which
# adds a pixel all round), then a morphological closing with a
# SILHOUETTE_CLOSING x SILHOUETTE_CLOSING square, which fills the gaps between
# samples without moving the outline. With 10,000 points radius 0 alone marks
# only about a quarter of a footprint's pixels at 224 px; on 30 real buildings
# the IoU with the label mask is 0.70 / 0.94 / 0.95 / 0.95 for closings of
# 3 / 5 / 7 / 9, so 7 is where it stops rising.
SILHOUETTE_CLOSING = 7

_PERSPECTIVE_MARGIN = 1e-3  # tz must stay this far above the highest point (positive depth)


@dataclass
class CameraFit:
    """A fitted camera translation and how well it explains the mask."""

    translation: np.ndarray  # (3,) tx, ty, tz
    bbox_iou: float
    mask_iou: float
    iterations: int
    model: str = "orthographic"

    @property
    def passed(self) -> bool:
        return self.bbox_iou >= PASS_IOU


def mask_bbox(mask: np.ndarray) -> np.ndarray:
    """``[left, right, top, bottom]`` pixel edges of a boolean mask's bounding box."""
    mask = np.asarray(mask, dtype=bool)
    cols = np.flatnonzero(mask.any(axis=0))
    rows = np.flatnonzero(mask.any(axis=1))
    if cols.size == 0:
        raise EngineError("cannot fit a camera to an empty mask: the building covers no pixel")
    return np.array([cols[0], cols[-1] + 1, rows[0], rows[-1] + 1], dtype=np.float64)


def projected_bbox(points: np.ndarray, translation, model: str = "orthographic") -> np.ndarray:
    """``[left, right, top, bottom]`` of the cloud projected through ``translation``."""
    uv, _ = project_numpy(points, translation, model)
    return np.array([uv[:, 0].min(), uv[:, 0].max(), uv[:, 1].min(), uv[:, 1].max()])


def bbox_iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two ``[left, right, top, bottom]`` boxes."""
    width = min(a[1], b[1]) - max(a[0], b[0])
    height = min(a[3], b[3]) - max(a[2], b[2])
    inter = max(width, 0.0) * max(height, 0.0)
    union = (a[1] - a[0]) * (a[3] - a[2]) + (b[1] - b[0]) * (b[3] - b[2]) - inter
    return float(inter / union) if union > 0 else 0.0


def cloud_silhouette(points: np.ndarray, translation, model: str = "orthographic",
                     size: int = IMAGE_SIZE) -> np.ndarray:
    """Boolean (size, size) silhouette of a cloud: radius-0 splats, then a closing (see SILHOUETTE_CLOSING)."""
    with torch.no_grad():
        covered = silhouette(torch.as_tensor(np.asarray(points), dtype=torch.float64)[None],
                             torch.as_tensor(np.asarray(translation, dtype=np.float64))[None],
                             model, size=size, radius=0)[0].numpy()
    kernel = np.ones((SILHOUETTE_CLOSING, SILHOUETTE_CLOSING), np.uint8)
    # Pad so the closing treats the outside of the image as empty rather than as a mirror.
    pad = SILHOUETTE_CLOSING
    padded = np.pad(covered.astype(np.uint8), pad)
    closed = cv2.morphologyEx(padded, cv2.MORPH_CLOSE, kernel)[pad:-pad, pad:-pad]
    return closed.astype(bool)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Pixelwise IoU of two boolean masks."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def _hull_points(points: np.ndarray) -> np.ndarray:
    """The cloud's convex-hull vertices (all points where the hull is degenerate)."""
    try:
        return points[ConvexHull(points).vertices]
    except (QhullError, ValueError):
        return points


def _initial_guess(points: np.ndarray, box: np.ndarray, model: str) -> np.ndarray:
    """Closed-form orthographic camera matching the boxes; for perspective, moved up by the cloud's height."""
    low, high = points[:, :2].min(axis=0), points[:, :2].max(axis=0)
    extent = np.maximum(high - low, 1e-9)
    gain = float(np.mean([(box[1] - box[0]) / extent[0], (box[3] - box[2]) / extent[1]]))
    gain = max(gain, 1e-6)
    tz = FOCAL / gain
    # u centre = C + gain * (x centre - tx); v centre = C - gain * (y centre - ty)
    tx = (low[0] + high[0]) / 2 - ((box[0] + box[1]) / 2 - PRINCIPAL) / gain
    ty = (low[1] + high[1]) / 2 + ((box[2] + box[3]) / 2 - PRINCIPAL) / gain
    guess = np.array([tx, ty, tz])
    if model == "perspective":
        guess[2] += max(float(points[:, 2].max()), 0.0)
    return guess


def fit_camera(points: np.ndarray, mask: np.ndarray, model: str = "orthographic", initial=None,
               tolerance: float = 1e-4, max_iterations: int = 1000) -> CameraFit:
    """Fit the camera translation that projects ``points`` (N, 3) onto the box of ``mask`` (S, S).

    ``mask`` is the letterboxed square mask; when S differs from
    engine.core.camera.IMAGE_SIZE its box is rescaled to the camera's image.

    ``initial`` defaults to a closed-form orthographic match of the boxes
    (raised by the cloud's height for perspective). For a ground-truth cloud,
    ``frame_camera(letterbox, centroid, radius)`` is the exact orthographic
    camera and the best start.
    """
    if model not in CAMERA_MODELS:
        raise ValueError(f"unknown camera model {model!r}; use one of {CAMERA_MODELS}")
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
        raise EngineError(f"cannot fit a camera to a cloud of shape {points.shape}: give (N, 3) points")
    mask = np.asarray(mask, dtype=bool)
    # The camera's image is IMAGE_SIZE pixels a side (engine.core.camera); a mask of another size is rescaled.
    target = mask_bbox(mask) * (IMAGE_SIZE / mask.shape[1])
    hull = _hull_points(points)

    if model == "perspective":
        tz_bounds = (float(hull[:, 2].max()) + _PERSPECTIVE_MARGIN, None)
    else:
        tz_bounds = (1e-6, None)
    t = np.array(initial if initial is not None else _initial_guess(points, target, model), dtype=np.float64)
    if t[2] <= tz_bounds[0]:
        t[2] = tz_bounds[0] + 1.0

    edges = {2: slice(0, 4), 0: slice(0, 2), 1: slice(2, 4)}  # parameter -> box edges in its cost

    def cost(t_full, which=slice(0, 4)):
        diff = projected_bbox(hull, t_full, model)[which] - target[which]
        return float(np.dot(diff, diff))

    def optimise(axis):
        def f(x):
            trial = t.copy()
            trial[axis] = x[0]
            value = cost(trial, edges[axis])
            return value if np.isfinite(value) else 1e18

        bounds = [tz_bounds] if axis == 2 else None
        result = minimize(f, x0=[t[axis]], method="Powell", bounds=bounds,
                          options={"xtol": 1e-8, "ftol": 1e-10})
        if np.isfinite(result.fun) and result.fun <= f([t[axis]]):
            t[axis] = float(np.atleast_1d(result.x)[0])

    current = cost(t)
    iterations = 0
    while iterations < max_iterations:
        iterations += 1
        for axis in (2, 0, 1):
            optimise(axis)
        new = cost(t)
        improvement = current - new
        current = new
        if improvement < tolerance:
            break

    box = projected_bbox(hull, t, model)
    fitted_mask = cloud_silhouette(points, t, model, size=mask.shape[0])
    return CameraFit(translation=t, bbox_iou=bbox_iou(box, target), mask_iou=mask_iou(fitted_mask, mask),
                     iterations=iterations, model=model)
