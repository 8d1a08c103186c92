"""The camera's projection in torch, a pure-torch point rasteriser with a z-buffer, and the projection conditioning.

Each point is splatted as a small square of ``(2 * radius + 1)`` pixels a side
into a depth buffer; a point is visible when its depth is within ``tolerance``
of the nearest depth at its own pixel. The splat keeps sparse clouds from
showing the ground through gaps in the roof; the tolerance keeps neighbours
on one sloped roof face from hiding each other.

Visible points receive the per-pixel conditioning at their pixel; occluded and
off-image points receive zeros, and a last channel says which is which (PC²
gave zeros only, which looks like background).
"""
from __future__ import annotations

import torch

import numpy as np

from ..core.camera import CAMERA_MODELS, FOCAL, IMAGE_SIZE, PRINCIPAL


def project(points: torch.Tensor, translation: torch.Tensor, model: str = "orthographic"):
    """Project points (B, N, 3) through cameras (B, 3); returns uv (B, N, 2) and depth (B, N)."""
    if model not in CAMERA_MODELS:
        raise ValueError(f"unknown camera model {model!r}; use one of {CAMERA_MODELS}")
    t = translation[:, None, :]
    depth = t[..., 2] - points[..., 2]
    if model == "perspective":
        gain = FOCAL / depth.clamp_min(1e-6)
    else:
        gain = (FOCAL / t[..., 2]).expand_as(depth)
    u = PRINCIPAL + gain * (points[..., 0] - t[..., 0])
    v = PRINCIPAL - gain * (points[..., 1] - t[..., 1])
    return torch.stack([u, v], dim=-1), depth



def project_numpy(points: np.ndarray, translation, model: str = "orthographic"):
    """Single-cloud numpy version of :func:`project` for fitting and tools."""
    uv, depth = project(torch.as_tensor(points, dtype=torch.float64)[None],
                        torch.as_tensor(np.asarray(translation, dtype=np.float64))[None], model)
    return uv[0].numpy(), depth[0].numpy()



def pixel_of(uv: torch.Tensor, size: int, image_size: int = IMAGE_SIZE):
    """Pixel indices (column, row) on a ``size`` grid of camera coordinates ``uv`` and an in-image mask."""
    scaled = uv * (size / image_size)
    col = torch.floor(scaled[..., 0]).long()
    row = torch.floor(scaled[..., 1]).long()
    inside = (col >= 0) & (col < size) & (row >= 0) & (row < size)
    return col, row, inside


def rasterise(uv: torch.Tensor, depth: torch.Tensor, size: int, radius: int = 1,
              tolerance: float = 0.05, image_size: int = IMAGE_SIZE):
    """Z-buffer points; returns flat pixel index (B, N), visibility (B, N) and the depth buffer (B, size, size)."""
    batch, count = depth.shape
    col, row, inside = pixel_of(uv, size, image_size)
    inside = inside & (depth > 0)
    depth = depth.detach()
    zbuffer = torch.full((batch * size * size,), float("inf"), dtype=depth.dtype, device=depth.device)
    base = (torch.arange(batch, device=depth.device) * size * size)[:, None]
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            r, c = row + dr, col + dc
            ok = inside & (r >= 0) & (r < size) & (c >= 0) & (c < size)
            index = (base + r.clamp(0, size - 1) * size + c.clamp(0, size - 1))[ok]
            zbuffer.scatter_reduce_(0, index, depth[ok], reduce="amin")
    flat = row.clamp(0, size - 1) * size + col.clamp(0, size - 1)
    nearest = zbuffer[(base + flat).reshape(-1)].reshape(batch, count)
    visible = inside & (depth <= nearest + tolerance)
    return flat, visible, zbuffer.reshape(batch, size, size)


def gather_visible(feature_map: torch.Tensor, flat: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
    """Per-point features (B, N, C + 1): the map at each visible point's pixel, zeros elsewhere, then visibility."""
    batch, channels = feature_map.shape[:2]
    flat_map = feature_map.reshape(batch, channels, -1)
    picked = torch.gather(flat_map, 2, flat[:, None, :].expand(-1, channels, -1)).transpose(1, 2)
    vis = visible.to(picked.dtype)[..., None]
    return torch.cat([picked * vis, vis], dim=-1)


def project_conditioning(points: torch.Tensor, translation: torch.Tensor, feature_map: torch.Tensor,
                         camera_model: str = "orthographic", radius: int = 1, tolerance: float = 0.05):
    """Project points through cameras and pick up ``feature_map`` (B, C, S, S) where they are visible."""
    uv, depth = project(points, translation, camera_model)
    flat, visible, _ = rasterise(uv, depth, feature_map.shape[-1], radius, tolerance)
    return gather_visible(feature_map, flat, visible)


def silhouette(points: torch.Tensor, translation: torch.Tensor, camera_model: str = "orthographic",
               size: int = IMAGE_SIZE, radius: int = 1) -> torch.Tensor:
    """Boolean (B, size, size) image of the pixels the splatted points cover."""
    uv, depth = project(points, translation, camera_model)
    _, _, zbuffer = rasterise(uv, depth, size, radius)
    return torch.isfinite(zbuffer)
