"""A contact sheet of generated buildings: the rendered view, the rendered mask, and the Blender-sampled points
seen from an oblique camera (coloured by height), with roof type, eave height and GSD under each.

    python -m bench.figures.datagen_contact_sheet DIR [DIR ...] [--count 16] [--out docs/datagen_contact_sheet.png]
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np

TILE = 150  # pixels per panel


def fit(image: np.ndarray) -> np.ndarray:
    """Letterbox ``image`` into a TILE x TILE panel."""
    scale = TILE / max(image.shape[:2])
    resized = cv2.resize(image, (max(1, round(image.shape[1] * scale)), max(1, round(image.shape[0] * scale))),
                         interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_NEAREST)
    panel = np.full((TILE, TILE, 3), 255, np.uint8)
    y, x = (TILE - resized.shape[0]) // 2, (TILE - resized.shape[1]) // 2
    panel[y:y + resized.shape[0], x:x + resized.shape[1]] = resized if resized.ndim == 3 else resized[..., None]
    return panel


def oblique(points: np.ndarray, elevation_deg: float = 35.0, azimuth_deg: float = 30.0) -> np.ndarray:
    """Points drawn far to near through an orthographic camera looking down at ``elevation_deg``."""
    centred = points - points.mean(axis=0)
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    x = centred[:, 0] * math.cos(a) - centred[:, 1] * math.sin(a)
    depth = centred[:, 0] * math.sin(a) + centred[:, 1] * math.cos(a)
    y = centred[:, 2] * math.cos(e) - depth * math.sin(e)  # screen up
    toward = depth * math.cos(e) + centred[:, 2] * math.sin(e)
    scale = 0.9 * TILE / max(np.ptp(x), np.ptp(y), 1e-6)
    cols = (TILE / 2 + (x - (x.max() + x.min()) / 2) * scale).astype(int)
    rows = (TILE / 2 - (y - (y.max() + y.min()) / 2) * scale).astype(int)
    heights = points[:, 2] / max(points[:, 2].max(), 1e-6)
    colours = cv2.applyColorMap((heights * 255).astype(np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)[:, 0]
    panel = np.full((TILE, TILE, 3), 255, np.uint8)
    for i in np.argsort(-toward):  # far first
        cv2.circle(panel, (cols[i], rows[i]), 1, tuple(int(c) for c in colours[i]), -1)
    return panel


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folders", nargs="+", help="generated folders, read in turn")
    parser.add_argument("--count", type=int, default=16)
    parser.add_argument("--columns", type=int, default=2, help="buildings per row")
    parser.add_argument("--out", default="docs/datagen_contact_sheet.png")
    args = parser.parse_args()
    buildings = [(Path(folder), p.stem) for folder in args.folders
                 for p in sorted((Path(folder) / "meta").glob("*.json"))][:args.count]
    if not buildings:
        print(f"no generated buildings in {', '.join(args.folders)} (no meta/*.json)", file=sys.stderr)
        return 2
    tiles = []
    for folder, name in buildings:
        meta = json.loads((folder / "meta" / f"{name}.json").read_text())
        view = cv2.imread(str(folder / "dt_roof_image" / f"{name}.jpg"))
        mask = cv2.cvtColor(cv2.imread(str(folder / "masks" / f"{name}.png"), cv2.IMREAD_GRAYSCALE), cv2.COLOR_GRAY2BGR)
        points = np.load(folder / "points" / f"{name}.npy")
        points = points[np.random.default_rng(0).permutation(len(points))[:4000]]
        row = np.hstack([fit(view), fit(mask), oblique(points)])
        caption = np.full((22, row.shape[1], 3), 255, np.uint8)
        text = (f"{meta['footprint']} {meta['roof']}, eaves {meta['eave_m']:.1f} m, top {meta['levels']['top_m']:.1f} m,"
                f" {meta['gsd_m']:.2f} m/px")
        cv2.putText(caption, text, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.pad(np.vstack([row, caption]), ((4, 4), (4, 4), (0, 0)), constant_values=255))
    while len(tiles) % args.columns:
        tiles.append(np.full_like(tiles[0], 255))
    sheet = np.vstack([np.hstack(tiles[i:i + args.columns]) for i in range(0, len(tiles), args.columns)])
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(args.out, sheet, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    print(f"wrote {args.out}: {len(buildings)} buildings, {sheet.shape[1]} x {sheet.shape[0]} px")
    return 0


if __name__ == "__main__":
    sys.exit(main())
