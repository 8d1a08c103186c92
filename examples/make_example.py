"""Draw the bundled example: an aerial view of an L-shaped house with a hip roof, and its footprint mask.

    python examples/make_example.py    # writes examples/l_house.jpg and examples/l_house_mask.png

The picture is made here, from a procedural building (no third-party imagery
is shipped): each roof plane is shaded by which way it faces, over a noisy
lawn and a driveway.
"""
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
WIDTH, HEIGHT = 420, 340
# The footprint: a main wing and a side wing (x right, y down, pixels).
MAIN = np.array([[60, 70], [360, 70], [360, 170], [60, 170]])
WING = np.array([[250, 170], [360, 170], [360, 290], [250, 290]])


def hip_roof_shading(mask: np.ndarray) -> np.ndarray:
    """Brightness of a hip roof over the mask: the slope direction follows the distance transform's gradient."""
    distance = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
    gy, gx = np.gradient(cv2.GaussianBlur(distance, (5, 5), 0))
    light = np.array([-0.6, -0.8])  # sun from the top-left
    facing = -(gx * light[0] + gy * light[1]) / (np.hypot(gx, gy) + 1e-6)
    return 0.72 + 0.25 * facing


def main():
    rng = np.random.default_rng(7)
    lawn = np.array([78, 122, 70], np.float32) + rng.normal(0, 9, (HEIGHT, WIDTH, 1)).astype(np.float32)
    image = np.repeat(lawn, 1, axis=2) * np.ones(3, np.float32)
    cv2.rectangle(image, (0, 185), (250, 250), (128, 128, 124), -1)  # driveway (BGR order below)
    mask = np.zeros((HEIGHT, WIDTH), np.uint8)
    cv2.fillPoly(mask, [MAIN, WING], 1)
    shadow = np.roll(np.roll(mask, 9, axis=0), 9, axis=1).astype(bool) & ~mask.astype(bool)
    image[shadow] *= 0.55
    shade = hip_roof_shading(mask)
    tiles = np.array([70, 80, 150], np.float32) + rng.normal(0, 6, (HEIGHT, WIDTH, 1)).astype(np.float32)
    roof = tiles * shade[..., None]
    image[mask.astype(bool)] = roof[mask.astype(bool)]
    cv2.imwrite(str(HERE / "l_house.jpg"), np.clip(image, 0, 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 92])
    cv2.imwrite(str(HERE / "l_house_mask.png"), mask * 255)


if __name__ == "__main__":
    main()
