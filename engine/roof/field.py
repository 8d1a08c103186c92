"""From the roof network's per-pixel outputs to a roof height field made of planar faces.

The network says, per pixel, which way the roof runs downhill, and (less
reliably, TRAINING-BUDGET.md) how high it is. Faces are read from the
directions: pixels are binned by their direction relative to the building's
dominant orientation (so the faces of a rotated building fall on bin centres),
and each connected region of one bin is a face. A face's plane rises from
its eave (its downhill-most pixels) against its direction, with one pitch
for the whole roof, scaled so that the highest point is the ridge (relative
height 1). One pitch is how most roofs are built, and how the training
roofs are: with the true directions this rule is off by 2.3 source pixels
of height on average (median 1.1) where the hip rule is off by 5.1, on 120
training buildings. Pixels in no face (ridges, fragments) take the plane of
the nearest face when it is close, and the network's own height elsewhere
(flat parts).
"""
from __future__ import annotations

import cv2
import numpy as np

# A direction vector shorter than this is no direction: a ridge, a flat part or an unsure pixel.
MIN_DIRECTION = 0.35
# Faces smaller than this many letterboxed pixels are noise.
MIN_FACE_PIXELS = 12
# Percentiles of a face's extent along its direction taken as its eave and top (robust to stray pixels).
EXTENT_PERCENTILES = (2.0, 98.0)
# Unassigned pixels within this many pixels of a face take its plane; farther ones the network's height.
GROW_PIXELS = 4.0
BINS = 8


def dominant_orientation(mask: np.ndarray) -> float:
    """The outline's dominant direction modulo 90 degrees, in radians (length-weighted 4-theta mean)."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    sin_sum = cos_sum = 0.0
    for contour in contours:
        loop = cv2.approxPolyDP(contour, 1.5, True)[:, 0, :].astype(np.float64)
        if len(loop) < 2:
            continue
        edges = np.roll(loop, -1, axis=0) - loop
        length = np.linalg.norm(edges, axis=1)
        angle = np.arctan2(edges[:, 1], edges[:, 0])
        sin_sum += float(np.sum(length * np.sin(4 * angle)))
        cos_sum += float(np.sum(length * np.cos(4 * angle)))
    return float(np.arctan2(sin_sum, cos_sum) / 4.0)


def face_labels(mask: np.ndarray, downhill: np.ndarray) -> np.ndarray:
    """Face id per pixel (0: none) from the downhill field (2, S, S) inside the mask."""
    magnitude = np.linalg.norm(downhill, axis=0)
    angle = np.arctan2(downhill[1], downhill[0]) - dominant_orientation(mask)
    bins = np.round(angle / (2 * np.pi / BINS)).astype(np.int64) % BINS
    valid = mask & (magnitude > MIN_DIRECTION)
    labels = np.zeros(mask.shape, dtype=np.int32)
    next_label = 1
    for b in range(BINS):
        count, components, stats, _ = cv2.connectedComponentsWithStats((valid & (bins == b)).astype(np.uint8), 4)
        for component in range(1, count):
            if stats[component, cv2.CC_STAT_AREA] >= MIN_FACE_PIXELS:
                labels[components == component] = next_label
                next_label += 1
    return labels


def planar_roof(mask: np.ndarray, downhill: np.ndarray, relative: np.ndarray) -> np.ndarray:
    """Relative roof height (S, S) in [0, 1] (0 off the mask) from the network's direction and height fields."""
    mask = np.asarray(mask, dtype=bool)
    relative = np.clip(np.asarray(relative, dtype=np.float64), 0.0, 1.0)
    labels = face_labels(mask, downhill)
    out = np.where(mask, relative, 0.0)
    if labels.max() == 0:
        return out
    rows, cols = np.indices(mask.shape)
    planes = {}
    for face in range(1, labels.max() + 1):
        inside = labels == face
        vector = downhill[:, inside].mean(axis=1)
        direction = vector / max(np.linalg.norm(vector), 1e-9)
        along = cols[inside] * direction[0] + rows[inside] * direction[1]
        top, eave = np.percentile(along, EXTENT_PERCENTILES)
        if eave - top >= 1.0:
            planes[face] = (direction, top, eave)
    if not planes:
        return out
    rise = max(eave - top for _, top, eave in planes.values())  # the run of the one pitch, eave to ridge

    def plane_height(face, r, c):
        direction, _, eave = planes[face]
        return np.clip((eave - (c * direction[0] + r * direction[1])) / rise, 0.0, 1.0)

    # Every pixel learns its nearest face pixel (distance transform with labels), then takes that plane.
    unassigned = np.isin(labels, list(planes), invert=True).astype(np.uint8)
    distance, nearest = cv2.distanceTransformWithLabels(unassigned, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    seeds = unassigned == 0
    seed_face = np.zeros(nearest.max() + 1, dtype=np.int32)
    seed_face[nearest[seeds]] = labels[seeds]
    owner = seed_face[nearest]
    grow = mask & (distance <= GROW_PIXELS) & np.isin(owner, list(planes))
    for face in planes:
        selected = grow & (owner == face)
        out[selected] = plane_height(face, rows[selected], cols[selected])
    return out
