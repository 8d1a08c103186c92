"""Building masks, every source in one place: a file, an array, a drawn outline, roof-label polygons.

A mask is a boolean (H, W) array at the source image's size, True on the
building. The roof network's automatic mask is the other source
(``engine.roof.reading``); a mask given is the truth.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import EngineError
from .imaging import read_image, read_pixels


def read_mask(path, shape=None) -> np.ndarray:
    """A boolean building mask (H, W) from an image file where the building is bright."""
    mask = read_pixels(path, cv2.IMREAD_GRAYSCALE, "mask", "give a black-and-white image of the building's footprint",
                 "not a readable image (re-export it as PNG)") > 127
    check_mask(mask, path, shape)
    return mask



def write_mask(path, mask: np.ndarray) -> None:
    """Write a boolean mask as a white-on-black PNG, atomically."""
    from .files import atomic_path

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise EngineError(f"mask output {path} must be a .png file (a lossless white-on-black image)")
    ok, encoded = cv2.imencode(".png", np.where(mask, 255, 0).astype(np.uint8))
    if not ok:
        raise EngineError(f"cannot encode the mask for {path}")
    with atomic_path(path) as temporary:
        temporary.write_bytes(encoded.tobytes())



def check_mask(mask: np.ndarray, name, shape=None) -> None:
    if shape is not None and mask.shape != tuple(shape):
        raise EngineError(f"mask {name} is {mask.shape[1]}x{mask.shape[0]} but the image is "
                          f"{shape[1]}x{shape[0]}: give the mask of this image, at its size")
    if mask.sum() < 16:
        raise EngineError(f"mask {name} is empty (fewer than 16 building pixels): mark the building white on black")



def polygon_mask(vertices: np.ndarray, faces, shape) -> np.ndarray:
    """The filled union of roof-face polygons (vertex rows are x, y in pixels).

    Faces are filled one at a time and OR-ed: cv2.fillPoly fills several
    polygons with the even-odd rule, so a duplicated or overlapping face would
    cut a hole. Vertices are shifted by half a pixel so that pixel (c, r) is
    set when its centre (c + 0.5, r + 0.5) is inside, the convention of the
    camera and rasteriser (pixel edges at integers).
    """
    mask = np.zeros(shape, dtype=np.uint8)
    for face in faces:
        if len(face) >= 3:
            polygon = np.round((vertices[np.asarray(face)] - 0.5) * 16).astype(np.int32)
            cv2.fillPoly(mask, [polygon], 1, lineType=cv2.LINE_8, shift=4)
    return mask.astype(bool)



def building_mask(mask, shape) -> np.ndarray | None:
    """The one place a given mask becomes the pipeline's: a file, a boolean array, or None (the roof network finds it)."""
    if mask is None:
        return None
    if isinstance(mask, np.ndarray):
        array = mask.astype(bool)
        check_mask(array, "array", shape)
        return array
    return read_mask(mask, shape)  # read_mask checks size and emptiness



def outline_mask(image, vertices: np.ndarray, faces) -> np.ndarray:
    """A drawn outline (vertices (V, 2) in the image's pixels, polygons as vertex lists) as the image's mask."""
    height, width = read_image(image).shape[:2]
    mask = polygon_mask(np.asarray(vertices, dtype=np.float64), faces, (height, width))
    check_mask(mask, "of the drawn outline", (height, width))
    return mask
