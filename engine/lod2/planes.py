"""Roof heights per pixel and the planes that explain them.

``height_raster`` turns a cloud into a roof height per source pixel (the
highest point over each cell of a grid sized to the cloud's density, holes
filled from the nearest cell). ``fit_planes`` finds the roof's planar faces
in such a raster by sequential RANSAC: a hypothesis is a plane through three
nearby samples, its support the samples within ``tolerance`` of it whose local
slope agrees with it (so a plane cannot reach across a ridge); the best plane
is refined by least squares and its samples removed, until what is left is
too small to be a face. ``label_pixels`` gives each footprint pixel the plane
that fits its height best.

Planes are ``(a, b, c)`` with z = a x + b y + c in the building frame.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

MAX_SLOPE_DEGREES = 70.0  # steeper than this is a wall, not a roof face
NORMAL_AGREEMENT_DEGREES = 20.0  # a sample supports a plane only if its local slope is this close
SAMPLES = 6000  # raster samples the fit works on (a grid thinned to about this many)
HYPOTHESES = 300  # RANSAC hypotheses per face
SCORING_SAMPLES = 1500  # samples each hypothesis is scored on
LOW_CELL_SHARE = 0.5  # a raster cell lower than this share of the median cell saw no roof point


def pixel_centres(shape, pixel_size: float):
    """Building-frame x and y of every pixel centre of an (H, W) raster."""
    rows, cols = np.indices(shape)
    return (cols + 0.5) * pixel_size, -(rows + 0.5) * pixel_size


def height_raster(points: np.ndarray, mask: np.ndarray, pixel_size: float, points_per_cell: float = 3.0):
    """Roof height per mask pixel (0 off it) from a building-frame cloud; None when no point lies over the mask.

    The grid's cell is sized so that about ``points_per_cell`` of the roof's
    points fall in each (a cloud has far fewer points than the mask pixels).
    """
    mask = np.asarray(mask, dtype=bool)
    points = np.asarray(points, dtype=np.float64)
    points = points[np.all(np.isfinite(points), axis=1)]
    cols = np.floor(points[:, 0] / pixel_size).astype(np.int64)
    rows = np.floor(-points[:, 1] / pixel_size).astype(np.int64)
    inside = (rows >= 0) & (rows < mask.shape[0]) & (cols >= 0) & (cols < mask.shape[1])
    inside[inside] = mask[rows[inside], cols[inside]]
    if inside.sum() < 3:
        return None
    rows, cols, heights = rows[inside], cols[inside], points[inside, 2]
    # Roughly a third of a building's points lie on its roof; a cell holds points_per_cell of them.
    cell = max(1, int(round(np.sqrt(points_per_cell * mask.sum() / max(len(heights) / 3.0, 1.0)))))
    shape = (-(-mask.shape[0] // cell), -(-mask.shape[1] // cell))
    top = np.full(shape, -np.inf)
    np.maximum.at(top, (rows // cell, cols // cell), heights)
    empty = ~np.isfinite(top)
    if empty.all():
        return None
    # A cell whose highest point is far below the others' caught only ground or wall points: no roof seen there.
    empty |= top < LOW_CELL_SHARE * np.median(top[~empty])
    if empty.all():
        return None
    _, (near_rows, near_cols) = ndimage.distance_transform_edt(empty, return_indices=True)
    filled = top[near_rows, near_cols]
    full = np.repeat(np.repeat(filled, cell, axis=0), cell, axis=1)[:mask.shape[0], :mask.shape[1]]
    return np.where(mask, full, 0.0).astype(np.float32)


@dataclass
class PlaneFit:
    planes: np.ndarray  # (K, 3): z = a x + b y + c
    support: np.ndarray  # (K,) samples each plane explains
    samples: int  # samples the fit worked on


def _local_normals(heights: np.ndarray, mask: np.ndarray, pixel_size: float, smoothing_px: float):
    """Unit normals (H, W, 3) of the height raster, smoothed within the mask (edges do not pull it down)."""
    weight = ndimage.gaussian_filter(mask.astype(np.float64), smoothing_px)
    smooth = ndimage.gaussian_filter(np.where(mask, heights, 0.0).astype(np.float64), smoothing_px)
    smooth = smooth / np.maximum(weight, 1e-6)
    d_row, d_col = np.gradient(smooth, pixel_size)
    normals = np.stack([-d_col, d_row, np.ones_like(smooth)], axis=-1)  # dz/dy = -dz/drow
    return normals / np.linalg.norm(normals, axis=-1, keepdims=True)


def _plane_normals(planes: np.ndarray) -> np.ndarray:
    """Unit upward normals (K, 3) of planes (K, 3)."""
    normals = np.column_stack([-planes[:, 0], -planes[:, 1], np.ones(len(planes))])
    return normals / np.linalg.norm(normals, axis=1, keepdims=True)


def _least_squares(x, y, z):
    design = np.column_stack([x, y, np.ones_like(x)])
    solution, *_ = np.linalg.lstsq(design, z, rcond=None)
    return solution


def fit_planes(heights: np.ndarray, mask: np.ndarray, pixel_size: float, tolerance: float,
               min_face_share: float = 0.01, max_planes: int = 16, seed: int = 0) -> PlaneFit:
    """Roof planes of a height raster over a mask, largest support first (see the module's docstring).

    ``tolerance`` is the largest distance (output units) of a roof point from
    its face; a face must explain at least ``min_face_share`` of the roof.
    """
    mask = np.asarray(mask, dtype=bool)
    # Away from the outline by a pixel or two: edge cells mix in wall tops and ground.
    core = ndimage.binary_erosion(mask, iterations=2)
    if core.sum() < 0.25 * mask.sum():
        core = mask
    stride = max(1, int(np.sqrt(core.sum() / SAMPLES)))
    grid = np.zeros_like(core)
    grid[::stride, ::stride] = True
    rows, cols = np.nonzero(core & grid)
    xs, ys = pixel_centres(mask.shape, pixel_size)
    x, y, z = xs[rows, cols], ys[rows, cols], heights[rows, cols].astype(np.float64)
    normals = _local_normals(heights, mask, pixel_size, smoothing_px=max(1.5, 1.5 * stride))[rows, cols]
    count = len(x)
    if count < 10:
        return PlaneFit(np.zeros((0, 3)), np.zeros(0, int), count)
    rng = np.random.default_rng(seed)
    remaining = np.ones(count, dtype=bool)
    neighbourhood = 8.0 * stride * pixel_size
    min_support = max(10, int(min_face_share * count))
    cos_agree = np.cos(np.radians(NORMAL_AGREEMENT_DEGREES))
    cos_steep = np.cos(np.radians(MAX_SLOPE_DEGREES))
    planes, support = [], []

    def supports(planes, which):
        """Whether the samples ``which`` (indices) lie within tolerance of each of ``planes`` (K, 3) with an
        agreeing slope: (K, len(which))."""
        a, b, c = (planes[:, [k]] for k in range(3))
        distance = np.abs(a * x[which] + b * y[which] + c - z[which])
        return (distance < tolerance * np.sqrt(a ** 2 + b ** 2 + 1)) & (_plane_normals(planes) @ normals[which].T
                                                                        > cos_agree)

    def inliers_of(plane, pool):
        members = np.zeros(count, dtype=bool)
        candidates = np.flatnonzero(pool)
        members[candidates[supports(plane[None], candidates)[0]]] = True
        return members

    for _ in range(2 * max_planes):
        if len(planes) >= max_planes or remaining.sum() < min_support:
            break
        pool = np.flatnonzero(remaining)
        # Hypotheses are scored on a random subset of the pool; the winner is then refined on all of it.
        scoring = pool if len(pool) <= SCORING_SAMPLES else rng.choice(pool, SCORING_SAMPLES, replace=False)
        # The hypotheses' samples are drawn one by one (each draw depends on the last); their planes are
        # solved, checked and scored all at once.
        picks, pool_x, pool_y = [], x[pool], y[pool]
        for _ in range(HYPOTHESES):
            first = pool[rng.integers(0, len(pool))]  # rng.choice(pool)'s draw, without its overhead
            near = pool[np.hypot(pool_x - x[first], pool_y - y[first]) < neighbourhood]
            if len(near) >= 3:
                picks.append(np.concatenate([[first], rng.choice(near, 2, replace=False)]))
        picks = np.array(picks, dtype=np.int64).reshape(-1, 3)
        designs = np.stack([x[picks], y[picks], np.ones(picks.shape)], axis=-1)  # (K, 3, 3)
        solvable = ~(np.abs(np.linalg.det(designs)) < 1e-9 * neighbourhood ** 2)
        hypotheses = np.linalg.solve(designs[solvable], z[picks[solvable]][..., None])[..., 0]
        hypotheses = hypotheses[~(_plane_normals(hypotheses)[:, 2] < cos_steep)]
        found = supports(hypotheses, scoring).sum(axis=1)
        best_count = int(found.max(initial=0))
        best = hypotheses[int(found.argmax())] if best_count > 0 else None  # the first of the most supported
        if best is None or best_count < min_support * len(scoring) / len(pool):
            break
        for _ in range(3):  # refit on the support, then take the support of the refit
            members = inliers_of(best, remaining)
            if members.sum() < 3:
                break
            best = _least_squares(x[members], y[members], z[members])
        members = inliers_of(best, remaining)
        if members.sum() < min_support:
            break
        remaining &= ~members
        if not _is_area(rows[members], cols[members], mask.shape, stride):
            continue  # a thin band (along a ridge, where smoothing flattens the slope) is not a face
        planes.append(best)
        support.append(int(members.sum()))
    return PlaneFit(np.array(planes).reshape(-1, 3), np.array(support, dtype=int), count)


def _is_area(rows, cols, shape, stride: int, band_cells: int = 2) -> bool:
    """Whether samples cover an area rather than a band: at least half of them survive an opening, on the
    sample grid, by a disc of radius ``band_cells`` grid cells."""
    grid = np.zeros((shape[0] // stride + 1, shape[1] // stride + 1), dtype=bool)
    grid[rows // stride, cols // stride] = True
    disc = np.hypot(*np.mgrid[-band_cells:band_cells + 1, -band_cells:band_cells + 1]) <= band_cells
    return ndimage.binary_opening(grid, disc)[rows // stride, cols // stride].mean() >= 0.5


def plane_heights(planes: np.ndarray, x, y) -> np.ndarray:
    """Heights (..., K) of every plane at the points (x, y)."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    return x[..., None] * planes[:, 0] + y[..., None] * planes[:, 1] + planes[:, 2]


def label_pixels(heights: np.ndarray, mask: np.ndarray, pixel_size: float, planes: np.ndarray) -> np.ndarray:
    """Each mask pixel's best-fitting plane (-1 off the mask), cleaned of specks by a majority filter."""
    xs, ys = pixel_centres(mask.shape, pixel_size)
    residual = np.abs(plane_heights(planes, xs, ys) - heights[..., None])
    labels = np.where(mask, residual.argmin(axis=-1), -1)
    votes = np.stack([ndimage.uniform_filter((labels == k).astype(np.float32), 5) for k in range(len(planes))])
    return np.where(mask, votes.argmax(axis=0), -1)
