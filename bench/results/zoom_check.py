"""The zoom check: the bundled L-house at full, half and quarter resolution, each with its own GSD,
reconstructed by the default model in metres; prints extents and heights (they should agree within 5 %).

    nice -n 19 python -m bench.results.zoom_check [--points 10000]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parents[2]


def main() -> int:
    from engine.pipeline import reconstruct

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--gsd", type=float, default=0.05, help="metres per pixel of the full-resolution image")
    args = parser.parse_args()
    image = cv2.imread(str(REPO / "examples" / "l_house.jpg"))
    mask = cv2.imread(str(REPO / "examples" / "l_house_mask.png"), cv2.IMREAD_GRAYSCALE)
    scratch = Path(tempfile.mkdtemp(prefix="aim2pc_zoom_"))
    print("zoom  gsd m/px  x extent m  y extent m  top m  p90 height m  pixel-unit ridge/width (before)")
    for factor in (1, 2, 4):
        size = (image.shape[1] // factor, image.shape[0] // factor)
        cv2.imwrite(str(scratch / f"{factor}.png"), cv2.resize(image, size, interpolation=cv2.INTER_AREA))
        cv2.imwrite(str(scratch / f"{factor}_mask.png"), cv2.resize(mask, size, interpolation=cv2.INTER_AREA))
        image_file, mask_file = scratch / f"{factor}.png", scratch / f"{factor}_mask.png"
        metric = reconstruct(image_file, mask=mask_file, points=args.points, gsd=args.gsd * factor).points
        pixels = reconstruct(image_file, mask=mask_file, points=args.points).points
        extent = np.ptp(metric, axis=0)
        print(f"1/{factor}  {args.gsd * factor:8.3f}  {extent[0]:10.2f}  {extent[1]:10.2f}  {metric[:, 2].max():5.2f}"
              f"  {np.percentile(metric[:, 2], 90):12.2f}  {pixels[:, 2].max() / np.ptp(pixels[:, 0]):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
