"""Draw a synthetic city block: an orthophoto GeoTIFF of procedural houses and a GeoJSON of their footprints.

    python examples/make_block.py                        # examples/block/block.tif + block.geojson (9 houses)
    python examples/make_block.py --count 500 --out /tmp/big_block

Houses are rectangles and L-shapes with hip roofs shaded by which way each
plane faces (as examples/make_example.py draws the L-house), on a grid with
jitter, in UTM zone 33N (EPSG:32633) at 0.1 m per pixel. The footprints are
written as RFC 7946 GeoJSON (WGS 84), so reading them exercises the
reprojection; half of them carry OpenStreetMap height attributes.
Nothing of any real place or dataset is used.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

CRS = "EPSG:32633"
ORIGIN = (500000.0, 5540000.0)  # top-left corner of the orthophoto, metres
GSD = 0.1
CELL = 22.0  # metres between house centres


def house_outline(rng, centre) -> np.ndarray:
    """A rectangle or an L, (N, 2) metres, counter-clockwise in x east / y north."""
    w, h = rng.uniform(8, 14), rng.uniform(7, 11)
    x, y = centre
    if rng.random() < 0.5:
        return np.array([[x - w / 2, y - h / 2], [x + w / 2, y - h / 2], [x + w / 2, y + h / 2], [x - w / 2, y + h / 2]])
    wing = rng.uniform(4, 6)
    return np.array([[x - w / 2, y - h / 2], [x + w / 2, y - h / 2], [x + w / 2, y + h / 2],
                     [x + w / 2 - wing, y + h / 2], [x + w / 2 - wing, y], [x - w / 2, y]])


def make_block(out, count: int = 12, seed: int = 0, gsd: float = GSD, world_file: bool = False) -> dict:
    """Write ``out/block.tif`` (and, with ``world_file``, ``block.png`` + ``.pgw`` + ``.prj``) and
    ``out/block.geojson``; returns the paths and each house's outline (metres) and attributes."""
    from pyproj import CRS as ProjCRS
    from pyproj import Transformer

    from engine.geo.orthophoto import write_geotiff

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    columns = int(np.ceil(np.sqrt(count)))
    rows = int(np.ceil(count / columns))
    width, height = int((columns * CELL + 10) / gsd), int((rows * CELL + 10) / gsd)
    lawn = np.array([70, 122, 78], np.float32) + rng.normal(0, 9, (height, width, 1)).astype(np.float32)
    image = lawn * np.ones(3, np.float32)  # RGB
    houses = []
    for number in range(count):
        r, c = divmod(number, columns)
        centre = (ORIGIN[0] + 5 + CELL * (c + 0.5) + rng.uniform(-2, 2),
                  ORIGIN[1] - 5 - CELL * (r + 0.5) + rng.uniform(-2, 2))
        outline = house_outline(rng, centre)
        pixels = np.column_stack([(outline[:, 0] - ORIGIN[0]) / gsd, (ORIGIN[1] - outline[:, 1]) / gsd])
        # Drawn in the house's own window of the image (a whole-image pass per house is slow at 500 houses).
        c0, r0 = np.floor(pixels.min(axis=0)).astype(int) - 4
        c1, r1 = np.ceil(pixels.max(axis=0)).astype(int) + 4
        mask = np.zeros((r1 - r0, c1 - c0), np.uint8)
        cv2.fillPoly(mask, [np.round((pixels - [c0, r0] - 0.5) * 16).astype(np.int32)], 1, shift=4)
        distance = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
        gy, gx = np.gradient(cv2.GaussianBlur(distance, (5, 5), 0))
        facing = -(gx * -0.6 + gy * -0.8) / (np.hypot(gx, gy) + 1e-6)
        tiles = np.array([150, 80, 70], np.float32) * (0.72 + 0.25 * facing)[..., None]
        inside = mask.astype(bool)
        image[r0:r1, c0:c1][inside] = tiles[inside]
        attributes = {"name": f"house {number}"}
        if number % 2 == 0:
            attributes.update({"height": round(float(rng.uniform(7, 14)), 2), "roof:height": 3.0})
        elif number % 4 == 1:
            attributes["building:levels"] = int(rng.integers(1, 4))
        houses.append({"id": f"H{number:04d}", "outline": outline, "attributes": attributes})
    rgb = np.clip(image, 0, 255).astype(np.uint8)
    transform = (gsd, 0.0, ORIGIN[0], 0.0, -gsd, ORIGIN[1])
    write_geotiff(out / "block.tif", rgb, transform, CRS)
    paths = {"tif": out / "block.tif", "geojson": out / "block.geojson"}
    if world_file:
        cv2.imwrite(str(out / "block.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        # A world file names the centre of the top-left pixel.
        (out / "block.pgw").write_text("\n".join(str(v) for v in (gsd, 0.0, 0.0, -gsd, ORIGIN[0] + gsd / 2,
                                                                   ORIGIN[1] - gsd / 2)) + "\n")
        (out / "block.prj").write_text(ProjCRS.from_user_input(CRS).to_wkt("WKT1_ESRI"))
        paths["png"] = out / "block.png"
    to_wgs84 = Transformer.from_crs(CRS, "EPSG:4326", always_xy=True)
    features = []
    for house in houses:
        lon, lat = to_wgs84.transform(house["outline"][:, 0], house["outline"][:, 1])
        ring = [[float(a), float(b)] for a, b in zip(lon, lat)]
        features.append({"type": "Feature", "id": house["id"], "properties": house["attributes"],
                         "geometry": {"type": "Polygon", "coordinates": [ring + ring[:1]]}})
    paths["geojson"].write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return {**{k: str(v) for k, v in paths.items()}, "houses": houses, "shape": (height, width)}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(HERE / "block"))
    parser.add_argument("--count", type=int, default=9)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    made = make_block(args.out, args.count, args.seed)
    print(f"wrote {made['tif']} ({made['shape'][1]} x {made['shape'][0]} px) and {made['geojson']}")


if __name__ == "__main__":
    main()
