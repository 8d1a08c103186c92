"""The automatic mask under the input changes real imagery brings.

    python -m bench.results.mask_robustness [--roofnet CKPT ...]
    python -m bench.results.mask_robustness --data data/roofgraph --split val [--roofnet CKPT ...]
    python -m bench.results.mask_robustness --data data/plant/synthetic_test_prepared --split all [--roofnet CKPT ...]

For each roof network (default: the bundled one) and each variant of
examples/l_house.jpg, written to a temporary file and read back by
``engine.core.imaging.read_image`` as ``reconstruct`` reads it: the IoU of the
automatic mask (``python -m engine segment``'s) against examples/l_house_mask.png.
With --data, the same for every building of a prepared split, and the mean
IoU over them: one photo is one building. The variants are then made of the
prepared 224-pixel letterboxed image (so the 16-bit stretch sees its padding,
and half size is half of that square) and scored against its label mask.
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

REPO = Path(__file__).resolve().parents[2]

from engine.data.dataset import PreparedDataset
from engine.errors import EngineError
from engine.core.imaging import read_image
from engine.roof.reading import centre_buildings
from engine.nets.checkpoints import load_roofnet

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
    try:
        found = centre_buildings(roofnet, [read_image(path)], None, [path.name])[0].mask
    except EngineError:
        return 0.0  # no building found at the centre
    truth = cv2.resize(truth.astype(np.uint8), found.shape[::-1], interpolation=cv2.INTER_NEAREST) > 0
    return float((found & truth).sum() / max(1, (found | truth).sum()))


def variant_ious(roofnets: list, bgr: np.ndarray, truth: np.ndarray, folder: Path) -> dict:
    """Per variant of one photo, each network's mask IoU."""
    out = {}
    for name, pixels in variants(bgr).items():
        path = folder / f"{len(out)}.png"
        cv2.imwrite(str(path), pixels)
        out[name] = [mask_iou(roofnet, path, truth) for roofnet in roofnets]
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--roofnet", action="append", help="a roof-network checkpoint (repeatable; default bundled)")
    parser.add_argument("--data", help="a prepared folder: every building of --split instead of the example")
    parser.add_argument("--split", default="val", choices=("train", "val", "all"),
                        help="with --data: the split (all: every building, as for a generated test set)")
    parser.add_argument("--limit", type=int, help="with --data: its first LIMIT buildings")
    args = parser.parse_args(argv)
    paths = args.roofnet or [None]
    roofnets = [load_roofnet(p) for p in paths]
    if args.data:
        dataset = PreparedDataset(args.data, split=None if args.split == "all" else args.split,
                                  limit=args.limit)
        if not len(dataset):
            raise SystemExit(f"error: {args.data} holds no {args.split} buildings: choose another --split")
        photos = ((cv2.cvtColor(item["image"], cv2.COLOR_RGB2BGR), item["mask"])
                  for item in (dataset[i] for i in range(len(dataset))))
    else:
        photos = [(cv2.imread(str(EXAMPLE)), cv2.imread(str(EXAMPLE_MASK), cv2.IMREAD_GRAYSCALE) > 127)]
    with tempfile.TemporaryDirectory() as folder:
        scores = [variant_ious(roofnets, bgr, truth, Path(folder)) for bgr, truth in photos]
    if args.data:
        print(f"{args.data} {args.split}: the mean mask IoU over {len(scores)} buildings")
    print("| variant | " + " | ".join(str(p or "bundled") for p in paths) + " |")
    print("| --- |" + " --- |" * len(paths))
    for name in scores[0]:
        means = np.mean([photo[name] for photo in scores], axis=0)
        print(f"| {name} | " + " | ".join(f"{value:.3f}" for value in means) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
