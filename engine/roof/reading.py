"""What the roof network reads from a photo: the building's mask and its roof height field.

``read_roofs`` runs the network on letterboxed photos. Without a mask it
first finds the building at the centre of the crop (the component of the
predicted mask under the centre, or the nearest one close to it), then reads
the roof again with that mask given, as it does when the user gives one.
``python -m engine segment IMAGE --out mask.png`` writes the automatic mask.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ..core.camera import Letterbox
from ..core.frame import EAVE_HEIGHT, RIDGE_HEIGHT
from ..core.imaging import unletterbox
from ..errors import EngineError
from ..nets.roofnet import image_batch, network_inputs

# A building whose nearest pixel is farther than this share of the crop from its centre is not "at the centre".
CENTRE_TOLERANCE = 0.12
# Fewer letterboxed pixels than this is no building.
MIN_BUILDING_PIXELS = 16
# A photo whose grey levels vary less than this (standard deviation, of 255) shows nothing: blank or uniform.
# The network has only seen crops with a building at the centre, so it is not asked about such an image.
UNIFORM_STD = 2.0


def shows_nothing(square: np.ndarray) -> bool:
    """A letterboxed photo that is blank or one colour (its black letterbox padding left out)."""
    grey = square.astype(np.float32).mean(axis=2)
    content = grey[square.max(axis=2) > 0]
    return len(content) < MIN_BUILDING_PIXELS or float(content.std()) < UNIFORM_STD


@dataclass
class RoofReading:
    square_mask: np.ndarray  # (S, S) bool: the building in the letterbox (given or found)
    relative: np.ndarray  # (S, S) relative roof height (0 eaves, 1 ridge), 0 off the mask
    probability: np.ndarray | None  # (S, S) the network's building probability when it found the mask


def no_building(name: str, why: str = "") -> EngineError:
    return EngineError(f"no building found at the centre of {name}{why}: crop the image around the building or "
                       f"give its footprint mask (--mask, white on black at the image's size)")


def centre_component(probability: np.ndarray, name: str = "the image", strict: bool = True) -> np.ndarray:
    """The connected building under (or nearest to) the centre of a letterboxed probability map.

    ``strict`` refuses a building farther than CENTRE_TOLERANCE from the centre; without it the
    nearest building is taken (evaluation, where every crop has one).
    """
    found = (probability > 0.5).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(found, connectivity=4)
    size = probability.shape[0]
    centre = size // 2
    best, best_distance = 0, np.inf
    for label in range(1, count):
        if stats[label, cv2.CC_STAT_AREA] < MIN_BUILDING_PIXELS:
            continue
        rows, cols = np.nonzero(labels == label)
        distance = float(np.min(np.hypot(rows + 0.5 - centre, cols + 0.5 - centre)))
        if distance < best_distance:
            best, best_distance = label, distance
    if best == 0 or (strict and best_distance > CENTRE_TOLERANCE * size):
        raise no_building(name)
    return labels == best


def read_roofs(roofnet, squares: list[np.ndarray], square_masks: list[np.ndarray | None] | None = None,
               names: list[str] | None = None, device="cpu", strict: bool = True) -> list[RoofReading]:
    """Masks and roof height fields of letterboxed photos (uint8 (S, S, 3)); a mask of None is found."""
    square_masks = list(square_masks) if square_masks is not None else [None] * len(squares)
    names = names or ["the image"] * len(squares)
    images = image_batch(squares).to(device)
    probabilities = [None] * len(squares)
    missing = [i for i, mask in enumerate(square_masks) if mask is None]
    for i in missing:
        if shows_nothing(squares[i]):
            raise no_building(names[i], " (the image is blank or a single colour)")
    resolution = roofnet.config.resolution
    with torch.no_grad():
        if missing:
            found = torch.sigmoid(roofnet(network_inputs(images[missing], None, resolution))["mask"])[:, 0]
            for i, probability in zip(missing, found.cpu().numpy()):
                probabilities[i] = probability
                square_masks[i] = centre_component(probability, names[i], strict)
        masks = torch.from_numpy(np.stack(square_masks).astype(np.float32))[:, None].to(device)
        outputs = roofnet(network_inputs(images, masks, resolution))
    relative = outputs["relative_height"][:, 0].cpu().numpy()
    # The network's own height is the field: on 48 validation buildings it is off by 3.4 source pixels on
    # average where planes fitted to its downhill directions were off by 4.7 and the hip rule by 5.4.
    return [RoofReading(mask, np.where(mask, np.clip(r, 0.0, 1.0), 0.0), p)
            for mask, r, p in zip(square_masks, relative, probabilities)]


def source_mask(reading: RoofReading, letterbox: Letterbox) -> np.ndarray:
    """The reading's building mask at the source image's resolution (H, W)."""
    square = reading.square_mask.astype(np.float32)
    if reading.probability is not None:  # the soft map resamples to a cleaner outline than the binary one
        square = np.where(reading.square_mask, reading.probability, 0.0)
    return unletterbox(square, letterbox) > 0.5


def source_roof_heights(relative: np.ndarray, mask: np.ndarray, letterbox: Letterbox) -> np.ndarray:
    """A letterboxed relative roof field as heights (source pixels) per source pixel, 0 off ``mask``."""
    relative = unletterbox(relative, letterbox)
    return np.where(mask, EAVE_HEIGHT + (RIDGE_HEIGHT - EAVE_HEIGHT) * relative, 0.0).astype(np.float32)
