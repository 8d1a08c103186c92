"""Buildings made from a footprint mask alone: the flat-roof baseline and the hip-roof prior.

Both extrude the mask's outline into walls and put a roof height field on
top, then sample points uniformly by area over ground, walls and roof, in the
building frame (x = column, y = -row, z = height; source pixels).

- ``flat``: walls and roof at mid-roof height (the baseline every evaluation reports);
- ``hip``: walls at eave height and a roof rising with the distance from the
  outline to the ridge height, the shape of a hip roof on a rectangle. The
  reverse diffusion starts from this cloud, noised, instead of pure noise.

Heights default to the RoofGraphDataset's construction (walls 75, roof tops
145 source-pixel units, CONVENTIONS.md).
"""
from __future__ import annotations

import cv2
import numpy as np

from ..core.frame import EAVE_HEIGHT, RIDGE_HEIGHT
from ..errors import EngineError

ROOF_KINDS = ("flat", "hip")


def roof_height_field(mask: np.ndarray, kind: str, eave: float = EAVE_HEIGHT, ridge: float = RIDGE_HEIGHT):
    """Roof height per mask pixel and the height of the walls that carry it."""
    if kind == "flat":
        middle = (eave + ridge) / 2.0
        return np.where(mask, middle, 0.0), middle
    if kind == "hip":
        distance = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5)
        peak = max(float(distance.max()), 1e-6)
        return np.where(mask, eave + (ridge - eave) * distance / peak, 0.0), eave
    raise ValueError(f"unknown roof kind {kind!r}; use one of {ROOF_KINDS}")


def outline_edges(mask: np.ndarray, dense: bool = False) -> np.ndarray:
    """Closed outline segments (E, 2, 2) of the mask, holes included, in pixel-centre coordinates.

    ``dense`` gives one segment per outline pixel step instead of one per straight run.
    """
    approximation = cv2.CHAIN_APPROX_NONE if dense else cv2.CHAIN_APPROX_SIMPLE
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, approximation)
    segments = []
    for contour in contours:
        loop = contour[:, 0, :].astype(np.float64) + 0.5
        if len(loop) >= 2:
            segments.append(np.stack([loop, np.roll(loop, -1, axis=0)], axis=1))
    return np.concatenate(segments) if segments else np.zeros((0, 2, 2))


def sample_extrusion(mask: np.ndarray, count: int, kind: str = "hip", seed: int = 0,
                     eave: float = EAVE_HEIGHT, ridge: float = RIDGE_HEIGHT) -> np.ndarray:
    """``count`` points (count, 3) sampled uniformly by area over the extruded building of ``mask``."""
    mask = np.asarray(mask, dtype=bool)
    if mask.sum() < 16:
        raise EngineError("the building mask is empty (fewer than 16 pixels): nothing to extrude")
    if mask.all():  # no outline: the roof rule's distance to it is undefined
        raise EngineError("the building mask covers the whole square image: leave background around the building "
                          "(give the mask of the building alone)")
    heights, wall_height = roof_height_field(mask, kind, eave, ridge)
    return sample_building(mask, heights, count, seed, wall_height)


def sample_building(mask: np.ndarray, heights: np.ndarray, count: int, seed: int = 0,
                    wall_height: float | None = None) -> np.ndarray:
    """``count`` points sampled by area over ground, walls and the roof height field ``heights`` on ``mask``.

    Walls stand on the outline at ``wall_height``, or, when it is None, rise to
    the roof's own height at each outline pixel, so gable walls reach the ridge.
    """
    mask = np.asarray(mask, dtype=bool)
    if mask.sum() < 16:
        raise EngineError("the building mask is empty (fewer than 16 pixels): nothing to extrude")
    rng = np.random.default_rng(seed)
    rows, cols = np.nonzero(mask)
    gy, gx = np.gradient(heights)
    roof_area = np.sqrt(1.0 + gx[rows, cols] ** 2 + gy[rows, cols] ** 2)
    edges = outline_edges(mask, dense=wall_height is None)
    if wall_height is None:
        ends = np.clip(np.floor(edges).astype(np.int64), 0, np.array(mask.shape[::-1]) - 1)  # (E, 2, [col, row])
        edge_height = 0.5 * (heights[ends[:, 0, 1], ends[:, 0, 0]] + heights[ends[:, 1, 1], ends[:, 1, 0]])
    else:
        edge_height = np.full(len(edges), float(wall_height))
    edge_length = np.linalg.norm(edges[:, 1] - edges[:, 0], axis=1)
    areas = np.concatenate([np.ones(len(rows)), roof_area, edge_length * edge_height])
    choice = rng.choice(len(areas), size=count, p=areas / areas.sum())
    jitter = rng.random((count, 2))
    points = np.empty((count, 3))

    ground = choice < len(rows)
    roof = (choice >= len(rows)) & (choice < 2 * len(rows))
    wall = choice >= 2 * len(rows)
    for selected, offset in ((ground, 0), (roof, len(rows))):
        pixel = choice[selected] - offset
        points[selected, 0] = cols[pixel] + jitter[selected, 0]
        points[selected, 1] = -(rows[pixel] + jitter[selected, 1])
        points[selected, 2] = 0.0 if offset == 0 else heights[rows[pixel], cols[pixel]]
    edge = edges[choice[wall] - 2 * len(rows)]
    along = jitter[wall, 0:1]
    position = edge[:, 0] + along * (edge[:, 1] - edge[:, 0])
    points[wall, 0] = position[:, 0]
    points[wall, 1] = -position[:, 1]
    points[wall, 2] = jitter[wall, 1] * edge_height[choice[wall] - 2 * len(rows)]
    return points


def normalise(points: np.ndarray):
    """Centroid, radius and the cloud moved into its unit sphere (CONVENTIONS.md's normalised frame)."""
    centroid = points.mean(axis=0)
    radius = float(np.linalg.norm(points - centroid, axis=1).max())
    if not np.isfinite(radius) or radius <= 0:
        raise EngineError("degenerate cloud: all points coincide, so it cannot be normalised")
    return centroid, radius, (points - centroid) / radius


PRIOR_SEED = 0


def extrusion_in_source(square_mask: np.ndarray, letterbox, count: int, kind: str, seed: int = PRIOR_SEED,
                        roof: np.ndarray | None = None, eave: float = EAVE_HEIGHT, ridge: float = RIDGE_HEIGHT):
    """The extruded building of a letterboxed mask, returned in the source image's building frame.

    ``kind`` is "flat" or "hip" (:func:`sample_extrusion`), or "field": the
    relative roof height ``roof`` (S, S) (0 at the eaves, 1 at the ridge) with
    walls up to the roof at the outline (:func:`sample_building`). ``eave`` and
    ``ridge`` are heights in source pixels (default: the RoofGraphDataset's).
    """
    eave, ridge = eave * letterbox.scale, ridge * letterbox.scale
    if kind == "field":
        heights = np.where(square_mask, eave + (ridge - eave) * np.clip(roof, 0.0, 1.0), 0.0)
        square = sample_building(square_mask, heights, count, seed)
    else:
        square = sample_extrusion(square_mask, count, kind, seed, eave=eave, ridge=ridge)
    col, row = letterbox.to_source(square[:, 0], -square[:, 1])
    return np.stack([col, -row, square[:, 2] / letterbox.scale], axis=1)


class BuildingPrior:
    """Where the reverse process starts: the building extruded from its mask and roof, its frame and camera.

    The roof is the hip rule of the mask, or a relative roof height field
    ``roof`` (S, S) read from the image (engine.roof), extruded with walls up
    to the roof at the outline.

    The cloud is built on the letterboxed mask (the resolution the network
    sees) and mapped back to source pixels, so a prepared dataset, which keeps
    that mask, rebuilds exactly the frame that inference uses. Training uses
    the same frame and camera, so the network sees in training what it sees in
    use (CONVENTIONS.md, "Inference has no ground truth").
    """

    def __init__(self, square_mask: np.ndarray, letterbox, count: int = 10000, seed: int = PRIOR_SEED,
                 roof: np.ndarray | None = None):
        from ..core.camera import frame_camera

        self.square_mask = np.asarray(square_mask, dtype=bool)
        self.roof = None if roof is None else np.asarray(roof, dtype=np.float64)
        self.kind = "hip" if roof is None else "field"
        self.points = extrusion_in_source(square_mask, letterbox, count, self.kind, seed, self.roof)
        self.centroid, self.radius, self.normalised = normalise(self.points)
        self.letterbox = letterbox
        self.camera = frame_camera(letterbox, self.centroid, self.radius)

    @classmethod
    def from_source_mask(cls, mask: np.ndarray, count: int = 10000, seed: int = PRIOR_SEED) -> "BuildingPrior":
        from ..core.camera import Letterbox
        from ..core.imaging import letterbox_mask

        return cls(letterbox_mask(mask), Letterbox(width=mask.shape[1], height=mask.shape[0]), count, seed)

    def camera_for(self, model: str) -> np.ndarray:
        """The camera of this frame for a camera model: exact when orthographic, AIM2PC's fit when perspective."""
        if model == "orthographic":
            return self.camera
        from ..nets.camera_fit import fit_camera  # scipy, needed for the perspective camera only

        start = self.camera + np.array([0.0, 0.0, max(float(self.normalised[:, 2].max()), 0.0)])
        return fit_camera(self.normalised, self.square_mask, model, initial=start).translation

    def height_map(self) -> np.ndarray:
        """The roof's height per letterboxed pixel in the normalised frame (ground level off the building)."""
        if self.roof is None:
            heights, _ = roof_height_field(self.square_mask, "hip", EAVE_HEIGHT, RIDGE_HEIGHT)
        else:
            heights = np.where(self.square_mask, EAVE_HEIGHT + (RIDGE_HEIGHT - EAVE_HEIGHT) * self.roof, 0.0)
        return ((heights - self.centroid[2]) / self.radius).astype(np.float32)

    def to_building(self, normalised: np.ndarray) -> np.ndarray:
        return np.asarray(normalised) * self.radius + self.centroid

    def to_normalised(self, building: np.ndarray) -> np.ndarray:
        return (np.asarray(building) - self.centroid) / self.radius
