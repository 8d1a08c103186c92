"""The automatic mask of the bundled example under the input changes real imagery brings.

    python bench/mask_robustness.py [--roofnet CKPT ...]

For each roof network (default: the bundled one) and each variant of
examples/l_house.jpg, written to a temporary file and read back by
``engine.imaging.read_image`` as ``reconstruct`` reads it: the IoU of the
automatic mask (``python -m engine segment``'s) against examples/l_house_mask.png.
Variants: the 8-bit RGB photo; one 8-bit band (grey); one 16-bit band holding
12-bit data (stretched 2-98 % on reading); 16-bit RGB with a dark, narrow
range (stretched per band); the photo at half and at a third of its size
(a coarser GSD, the same crop).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from engine.errors import EngineError  # noqa: E402
from engine.imaging import letterbox_image, read_image  # noqa: E402
from engine.roof.segment import read_roofs, source_mask  # noqa: E402
from engine.roof.weights import load_roofnet  # noqa: E402

EXAMPLE, EXAMPLE_MASK = REPO / "examples" / "l_house.jpg", REPO / "examples" / "l_house_mask.png"


def variants(bgr: np.ndarray) -> dict:
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    height, width = grey.shape
    return {
        "8-bit RGB": bgr,
        "8-bit grey": grey,
        "16-bit grey (12-bit data)": grey.astype(np.uint16) * 16,
        "16-bit RGB, dark narrow range": (bgr.astype(np.uint16) * 8 + 1000),
        "half size": cv2.resize(bgr, (width // 2, height // 2), interpolation=cv2.INTER_AREA),
        "third size": cv2.resize(bgr, (width // 3, height // 3), interpolation=cv2.INTER_AREA),
    }


def mask_iou(roofnet, path: Path, truth: np.ndarray) -> float:
    square, letterbox = letterbox_image(read_image(path))
    try:
        (reading,) = read_roofs(roofnet, [square], None, [path.name])
    except EngineError:
        return 0.0  # no building found at the centre
    found = source_mask(reading, letterbox)
    truth = cv2.resize(truth.astype(np.uint8), found.shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
    return float((found & truth).sum() / max(1, (found | truth).sum()))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--roofnet", action="append", help="a roof-network checkpoint (repeatable; default bundled)")
    args = parser.parse_args(argv)
    paths = args.roofnet or [None]
    truth = cv2.imread(str(EXAMPLE_MASK), cv2.IMREAD_GRAYSCALE) > 127
    with tempfile.TemporaryDirectory() as folder:
        files = {}
        for name, pixels in variants(cv2.imread(str(EXAMPLE))).items():
            files[name] = Path(folder) / f"{len(files)}.png"
            cv2.imwrite(str(files[name]), pixels)
        print("| variant | " + " | ".join(str(p or "bundled") for p in paths) + " |")
        print("| --- |" + " --- |" * len(paths))
        roofnets = [load_roofnet(p) for p in paths]
        for name, path in files.items():
            print(f"| {name} | " + " | ".join(f"{mask_iou(r, path, truth):.3f}" for r in roofnets) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
