"""What the roof network reads from a photo: the building's mask and its roof height field.

``centre_buildings`` finds the building at the centre of photos of any size and scale, in two reads:
the first on the whole photo letterboxed (or, with a known GSD, on a CONTEXT_WINDOW_M window at its
centre) finds the component under the centre, or the nearest one close to it; where that component
fills less than REFRAME_BELOW of the network's square, the photo is cropped again around it in the
training framing (settings.MARGIN_SHARE) and read a second time, so that a house 15 px across is read
at the network's full resolution. The second read replaces the first only where the mask is at least as
sure of it (``mask_presence``): zoomed onto a part of a house, it takes the part for the whole. The mask comes
back at the photo's pixels, with its ``presence``: how sure the network is that a building stands at the
centre of the first read, from its presence head where it has one (engine.nets.roofnet.PresenceHead), else
``mask_presence``; under the network's ``config.presence_threshold`` the photo is refused. Every read averages the building probability over the
square's eight symmetries (AVERAGED_SYMMETRIES). ``read_roofs`` reads the
roof with each mask given (finding the missing ones on the letterboxed squares).
``python -m engine segment IMAGE --out mask.png`` writes the automatic mask.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from ..core.camera import Letterbox
from ..core.frame import EAVE_HEIGHT, RIDGE_HEIGHT
from ..core.imaging import framed_square, letterbox_image, square_crop, unletterbox
from ..errors import EngineError
from ..nets.roofnet import image_batch, network_inputs
from ..settings import MARGIN_SHARE

# A building whose nearest pixel is farther than this share of the crop from its centre is not "at the centre".
CENTRE_TOLERANCE = 0.12
# Fewer letterboxed pixels than this is no building.
MIN_BUILDING_PIXELS = 16
# A photo whose grey levels vary less than this (standard deviation, of 255) shows nothing: blank or uniform.
# The network has only seen crops with a building at the centre, so it is not asked about such an image.
UNIFORM_STD = 2.0
# The most ground (metres, the window's side) the first read looks at when the GSD is known: a large house or a
# small block of flats with its yard and street. A wider photo letterboxed into the network's square would
# shrink its centre building to a few pixels (a 400 px image at 0.5 m/px: 200 m, a 15 m house 8 of 224 px).
CONTEXT_WINDOW_M = 80.0
# A building the first read found filling at least this share of the square's side (on its larger side) is
# already near the training framing (204 of 224 px, 0.91): its mask is kept. A smaller one is read again. On 80
# validation buildings shrunk into a black square, the second read lifts the mean IoU from 0.958 to 0.964 where
# they fill 0.73 of it, 0.949 to 0.962 at 0.61, 0.918 to 0.960 at 0.46, 0.296 to 0.917 at 0.18. On real
# single-house crops it helps where the house is small in the crop and hurts where the house fills it; kept only
# where it is at least as sure as the first, it costs little in either case
# (docs/experiments/2026-12-24-automatic-mask-real-crops.md).
REFRAME_BELOW = 0.75
# The square's eight symmetries: 0 to 3 quarter turns, without and with a mirror. The building probability
# averaged over all eight lifts real single-house crops' mean IoU by 0.01 to 0.03 (a mirror alone or the four
# turns alone about as much where the house fills the crop), for eight passes of the network instead of one.
DIHEDRAL = tuple((turns, mirror) for mirror in (False, True) for turns in range(4))
AVERAGED_SYMMETRIES = DIHEDRAL


def shows_nothing(square: np.ndarray) -> bool:
    """A letterboxed photo that is blank or one colour (its black letterbox padding left out)."""
    grey = square.astype(np.float32).mean(axis=2)
    content = grey[square.max(axis=2) > 0]
    return len(content) < MIN_BUILDING_PIXELS or float(content.std()) < UNIFORM_STD


@dataclass
class FoundBuilding:
    mask: np.ndarray  # (H, W) bool at the photo's own pixels
    presence: float  # how sure the network is that a building stands there (the module's docstring)


def mask_presence(probability: np.ndarray, component: np.ndarray) -> float:
    """How sure the network's mask is of a found component: its probability's 10th percentile over it."""
    return float(np.percentile(probability[component], 10))


@dataclass
class RoofReading:
    square_mask: np.ndarray  # (S, S) bool: the building in the letterbox (given or found)
    relative: np.ndarray  # (S, S) relative roof height (0 eaves, 1 ridge), 0 off the mask
    downhill: np.ndarray | None = None  # (2, S, S) the roof's downhill direction (d column, d row): its faces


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


def turned(images: torch.Tensor, symmetry: tuple[int, bool]) -> torch.Tensor:
    """(..., S, S) turned by one of the square's symmetries: ``turns`` quarter turns, then a mirror or not."""
    turns, mirror = symmetry
    images = torch.rot90(images, turns, dims=(-2, -1))
    return torch.flip(images, dims=(-1,)) if mirror else images


def turned_back(images: torch.Tensor, symmetry: tuple[int, bool]) -> torch.Tensor:
    """The inverse of ``turned``: the mirror undone, then the turns."""
    turns, mirror = symmetry
    images = torch.flip(images, dims=(-1,)) if mirror else images
    return torch.rot90(images, -turns, dims=(-2, -1))


def building_probabilities(roofnet, squares: list[np.ndarray], device="cpu",
                           symmetries: tuple[tuple[int, bool], ...] = AVERAGED_SYMMETRIES) -> np.ndarray:
    """The network's building probability (B, S, S) for letterboxed photos, no mask given, averaged over
    ``symmetries`` of the square (each photo turned, read, and its probability turned back). Only the mask is
    averaged: the roof's downhill field would have to turn with it."""
    return averaged_reads(roofnet, squares, device, symmetries)[0]


def averaged_reads(roofnet, squares: list[np.ndarray], device="cpu",
                   symmetries: tuple[tuple[int, bool], ...] = AVERAGED_SYMMETRIES):
    """``building_probabilities`` and, for a network with a presence head, its probability that a building
    stands at the centre of each square (B,), averaged over the same symmetries (None without a head)."""
    images = image_batch(squares).to(device)
    batch = torch.cat([turned(images, symmetry) for symmetry in symmetries])
    with torch.no_grad():
        outputs = roofnet(network_inputs(batch, None, roofnet.config.resolution))
    probabilities = torch.sigmoid(outputs["mask"])[:, 0].reshape(len(symmetries), len(squares),
                                                                 *outputs["mask"].shape[-2:])
    averaged = sum(turned_back(probability, symmetry) for probability, symmetry in zip(probabilities, symmetries))
    present = outputs.get("presence")
    if present is not None:
        present = torch.sigmoid(present).reshape(len(symmetries), len(squares)).mean(0).cpu().numpy()
    return (averaged / len(symmetries)).cpu().numpy(), present


def context_window(image: np.ndarray, gsd: float | None) -> tuple[int, int, int, int]:
    """(top, left, height, width) of the part of ``image`` the first read looks at: all of it, or with a known
    GSD at most CONTEXT_WINDOW_M of ground on each side, at its centre."""
    height, width = image.shape[:2]
    if gsd is None:
        return 0, 0, height, width
    side = max(1, int(round(CONTEXT_WINDOW_M / gsd)))
    rows, cols = min(height, side), min(width, side)
    return (height - rows) // 2, (width - cols) // 2, rows, cols


def soft_mask(component: np.ndarray, probability: np.ndarray, letterbox: Letterbox) -> np.ndarray:
    """A component of a letterboxed probability map as a mask at its crop's resolution: the soft map resamples
    to a cleaner outline than the binary one."""
    return unletterbox(np.where(component, probability, 0.0), letterbox) > 0.5


def placed(mask: np.ndarray, top: int, left: int, shape) -> np.ndarray:
    """A crop's mask set into a (H, W) mask of the image it was cut from at (top, left), clipped to it."""
    out = np.zeros(shape, bool)
    rows = slice(max(0, top), min(shape[0], top + mask.shape[0]))
    cols = slice(max(0, left), min(shape[1], left + mask.shape[1]))
    if rows.start < rows.stop and cols.start < cols.stop:
        out[rows, cols] = mask[rows.start - top:rows.stop - top, cols.start - left:cols.stop - left]
    return out


def centre_buildings(roofnet, images: list[np.ndarray], gsds: list[float | None] | None = None,
                     names: list[str] | None = None, device="cpu", strict: bool = True,
                     min_presence: float | None = None) -> list[FoundBuilding]:
    """The building at the centre of each RGB uint8 photo (see the module's docstring), its mask at the photo's
    own pixels; ``gsds``: metres per pixel, None where unknown. A photo with no building at its centre, or one the
    network is unsure of (presence under ``min_presence``, default the network's own
    ``config.presence_threshold``), is refused (no_building) naming it; ``strict=False`` (evaluation, where every
    photo has one) takes the nearest building however far and however unsure."""
    if not images:
        return []
    gsds = list(gsds) if gsds is not None else [None] * len(images)
    names = names or ["the image"] * len(images)
    min_presence = roofnet.config.presence_threshold if min_presence is None else min_presence
    windows = [context_window(image, gsd) for image, gsd in zip(images, gsds)]
    first = [letterbox_image(image[top:top + rows, left:left + cols]) for image, (top, left, rows, cols)
             in zip(images, windows)]
    for (square, _), name in zip(first, names):
        if shows_nothing(square):
            raise no_building(name, " (the image is blank or a single colour)")
    found, sureness, again = [], [], []  # again: (index, top, left, side) of the photos read a second time
    probabilities, presences = averaged_reads(roofnet, [square for square, _ in first], device)
    for index, ((square, letterbox), probability) in enumerate(zip(first, probabilities)):
        component = centre_component(probability, names[index], strict)
        top, left = windows[index][:2]
        mask = placed(soft_mask(component, probability, letterbox), top, left, images[index].shape[:2])
        sureness.append(mask_presence(probability, component))
        found.append(FoundBuilding(mask, sureness[-1] if presences is None else float(presences[index])))
        rows, cols = np.nonzero(component)
        if max(np.ptp(rows), np.ptp(cols)) + 1 < REFRAME_BELOW * letterbox.size and mask.any():
            rows, cols = np.nonzero(mask)
            again.append((index, *framed_square(rows.min(), cols.min(), np.ptp(rows) + 1, np.ptp(cols) + 1,
                                                MARGIN_SHARE)))
    if again:
        second = [letterbox_image(square_crop(images[index], top, left, side)) for index, top, left, side in again]
        probabilities = building_probabilities(roofnet, [square for square, _ in second], device)
        for (index, top, left, side), (_, letterbox), probability in zip(again, second, probabilities):
            try:
                component = centre_component(probability, names[index], strict)
            except EngineError:
                if strict:
                    raise
                continue  # the nearest building however far: the first read's stands
            if mask_presence(probability, component) >= sureness[index]:  # else the zoomed read locked onto a part
                found[index].mask = placed(soft_mask(component, probability, letterbox), top, left,
                                           images[index].shape[:2])
    for building, name in zip(found, names):
        if strict and building.presence < min_presence:
            raise no_building(name, f" (the roof network's presence score there is {building.presence:.2f}, under "
                                    f"its threshold {min_presence:g})")
    return found


def scale_note(gsd: float | None) -> str | None:
    """What was assumed of a photo's scale when its GSD is unknown, for the building found in it (None when the
    GSD is known)."""
    if gsd is not None:
        return None
    return ("the image's GSD is unknown (no --gsd, no GeoTIFF or world file): the building was looked for in the "
            "whole image, and read again around itself where it is small in it")


def read_roofs(roofnet, squares: list[np.ndarray], square_masks: list[np.ndarray | None] | None = None,
               names: list[str] | None = None, device="cpu", strict: bool = True) -> list[RoofReading]:
    """Masks and roof height fields of letterboxed photos (uint8 (S, S, 3)); a mask of None is found
    (centre_buildings on the square itself)."""
    square_masks = list(square_masks) if square_masks is not None else [None] * len(squares)
    names = names or ["the image"] * len(squares)
    missing = [i for i, mask in enumerate(square_masks) if mask is None]
    if missing:
        found = centre_buildings(roofnet, [squares[i] for i in missing], None, [names[i] for i in missing], device,
                               strict)
        for i, building in zip(missing, found):
            square_masks[i] = building.mask
    images = image_batch(squares).to(device)
    with torch.no_grad():
        masks = torch.from_numpy(np.stack(square_masks).astype(np.float32))[:, None].to(device)
        outputs = roofnet(network_inputs(images, masks, roofnet.config.resolution))
    relative = outputs["relative_height"][:, 0].cpu().numpy()
    downhill = outputs["downhill"].cpu().numpy()
    # The network's own height is the field: on 48 validation buildings it is off by 3.4 source pixels on
    # average where planes fitted to its downhill directions were off by 4.7 and the hip rule by 5.4.
    return [RoofReading(mask, np.where(mask, np.clip(r, 0.0, 1.0), 0.0), d)
            for mask, r, d in zip(square_masks, relative, downhill)]


def source_roof_heights(relative: np.ndarray, mask: np.ndarray, letterbox: Letterbox) -> np.ndarray:
    """A letterboxed relative roof field as heights (source pixels) per source pixel, 0 off ``mask``."""
    relative = unletterbox(relative, letterbox)
    return np.where(mask, EAVE_HEIGHT + (RIDGE_HEIGHT - EAVE_HEIGHT) * relative, 0.0).astype(np.float32)
