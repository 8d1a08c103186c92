"""A PNG report of a prepared dataset: per building the image, the mask, the Sobel map and the
ground-truth cloud projected through the fitted cameras and through the inference camera rule.

    python -m bench.figures.prepare_report data/roofgraph --out report.png [--names A B ...] [--count 6]

Without --names it shows the buildings of lowest and highest orthographic
bbox IoU and a few between, so failures are on the page. Colours over the
image: green = orthographic fit, magenta = perspective fit, yellow outline =
the mask; the last column is the truth through the camera rule (the camera
training and inference use, built from the mask alone). Needs cv2 only.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np


from engine.core.camera import IMAGE_SIZE
from engine.nets.projection import project_numpy
from engine.data.dataset import PreparedDataset

TILE = 224
COLOURS = {"orthographic": (0, 220, 0), "perspective": (230, 0, 230), "rule": (255, 190, 0)}  # BGR


def _tile(image: np.ndarray) -> np.ndarray:
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=2)
    return cv2.resize(image, (TILE, TILE), interpolation=cv2.INTER_NEAREST)


def _outline(tile: np.ndarray, mask: np.ndarray) -> np.ndarray:
    scaled = cv2.resize(mask.astype(np.uint8), (TILE, TILE), interpolation=cv2.INTER_NEAREST)
    contours, _ = cv2.findContours(scaled, cv2.RETR_LIST, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(tile, contours, -1, (0, 255, 255), 1)
    return tile


def _overlay(base: np.ndarray, points: np.ndarray, camera, model: str, colour, size: int, step: int = 4):
    uv, _ = project_numpy(points[::step], camera, model)
    uv = uv * (TILE / IMAGE_SIZE)
    for u, v in uv:
        if 0 <= u < TILE and 0 <= v < TILE:
            base[int(v), int(u)] = colour
    return base


def _label(tile: np.ndarray, text: str) -> np.ndarray:
    cv2.putText(tile, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(tile, text, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def building_row(sample: dict, entry: dict) -> np.ndarray:
    image = cv2.cvtColor(sample["image"], cv2.COLOR_RGB2BGR)
    size = image.shape[0]
    mask = sample["mask"]
    sobel = np.clip(sample["sobel"].astype(np.float32) * 255, 0, 255).astype(np.uint8)
    points = sample["points"].astype(np.float64)
    cams = entry["cameras"]
    tiles = [_label(_tile(image), f"{sample['name']} {entry['width']}x{entry['height']}"),
             _label(_tile((mask * 255).astype(np.uint8)), f"mask ({entry['split']})"),
             _label(_tile(sobel), "masked sobel")]
    for model in ("orthographic", "perspective"):
        tile = _outline(_tile(image) // 2, mask)
        _overlay(tile, points, sample[f"camera_{model}"], model, COLOURS[model], size)
        c = cams[model]
        tiles.append(_label(tile, f"{model[:5]} bbox {c['bbox_iou']:.3f} mask {c['mask_iou']:.3f}"))
    # The truth in the prior's frame, through the camera rule (no ground truth used for the camera).
    building = points * float(sample["radius"]) + sample["centroid"]
    in_prior = (building - sample["prior_centroid"]) / float(sample["prior_radius"])
    tile = _outline(_tile(image) // 2, mask)
    _overlay(tile, in_prior, sample["camera_rule"], "orthographic", COLOURS["rule"], size)
    tiles.append(_label(tile, f"camera rule, scale {float(sample['prior_radius']) / float(sample['radius']):.3f}"))
    return np.concatenate(tiles, axis=1)


def pick_names(data: PreparedDataset, count: int) -> list[str]:
    order = sorted(range(len(data)), key=lambda i: data.entry(i)["cameras"]["orthographic"]["bbox_iou"])
    if len(order) <= count:
        return [data.names[i] for i in order]
    persp = sorted(range(len(data)), key=lambda i: data.entry(i)["cameras"]["perspective"]["bbox_iou"])
    chosen = [order[0], persp[0]]
    for q in np.linspace(0, len(order) - 1, max(count - 2, 1)).round().astype(int)[1:]:
        if order[q] not in chosen:
            chosen.append(order[q])
    return [data.names[i] for i in chosen[:count]]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("data", help="prepared dataset folder (python -m engine prepare --out)")
    parser.add_argument("--out", default="prepare_report.png")
    parser.add_argument("--names", nargs="*", default=None, help="buildings to show (default: a spread by IoU)")
    parser.add_argument("--count", type=int, default=6)
    args = parser.parse_args(argv)
    data = PreparedDataset(args.data, split=None)
    names = args.names or pick_names(data, args.count)
    where = {name: i for i, name in enumerate(data.names)}
    missing = [n for n in names if n not in where]
    if missing:
        print(f"error: not in {args.data}: {', '.join(missing)}", file=sys.stderr)
        return 2
    rows = [building_row(data[where[n]], data.entry(where[n])) for n in names]
    legend = np.full((22, rows[0].shape[1], 3), 255, np.uint8)
    cv2.putText(legend, "green: orthographic fit   magenta: perspective fit   blue: truth via camera rule   "
                "yellow: mask outline   (RoofGraphDataset, Ren et al. 2021, CC BY-NC 4.0)",
                (6, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    page = np.concatenate([legend] + rows, axis=0)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(args.out, page):
        print(f"error: cannot write {args.out}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: {', '.join(names)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
