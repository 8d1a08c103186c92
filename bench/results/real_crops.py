"""The automatic mask on real single-house crops, cut the way users call ``segment`` and ``reconstruct``.

    python -m bench.results.real_crops [--limit N] [--roof-checkpoint CKPT] [--out runs/real_crops]

Each house of ``../shared/realworld`` (the orthophotos of ign_bresse and ign_montpellier, the footprint
rasterised as the truth) and of the held-out sources of ``../shared/realworld-train``
(engine.data.realworld.HELD_OUT_SOURCES; a labelled component of a tile, whole, of house size) is cut out in two
ways, with fixed draws (SEED) so that two runs compare house by house:

- centred: a square window (engine.training.user_crops, which cuts the training sources' houses alike) WINDOW_FACTORS times the house's larger side, the house at its centre, RGB as the
  source has it; read with the source's GSD given and with none;
- off-centre: the same kind of window, its centre moved by up to OFF_CENTRE of its side, stored as one 16-bit
  band (a random grey mix, gain and offset: a satellite product's panchromatic band) and read back as a file
  is (engine.core.imaging.to_rgb8); read with no GSD.

A held-out source's window is kept where it lies wholly inside its tile (a real photo has no black padding); a
realworld set's window is cut by its image's edge where it leaves it (ign_montpellier's houses run off the image;
their truth is what the image shows). The truth is the house
alone, its neighbours left out. Per source and way: the mean IoU and 10th percentile of the reading
(``engine.roof.reading.centre_buildings``, with strict=False: every crop holds a house), beside a no-look
baseline, a centred disc covering a quarter of the window (an ellipse where the image's edge cut it).

It prints the table and writes it, with every crop's IoU, to OUT/real_crops.json (atomically).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np

from engine.core.files import atomic_path
from engine.core.imaging import read_image
from engine.data.realworld import HELD_OUT_SOURCES, tiles
from engine.errors import EngineError
from engine.nets.checkpoints import load_roofnet
from engine.roof.reading import centre_buildings
from engine.training.user_crops import house_labels, house_windows, single_band_16bit

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared"
SEED = 0
REALWORLD_SETS = ("ign_bresse", "ign_montpellier")
# The no-look baseline: a disc at the window's centre covering this share of it.
BASELINE_SHARE = 0.25
DEFAULT_LIMIT = 25  # houses per held-out source (in tile order, every n-th), so a run takes minutes


def iou(found: np.ndarray, truth: np.ndarray) -> float:
    return float((found & truth).sum() / max(1, (found | truth).sum()))


def centred_disc(shape, share: float = BASELINE_SHARE) -> np.ndarray:
    """(H, W) bool: the disc covering ``share`` of an (H, W) window, an ellipse where the window is not square."""
    height, width = shape
    rows, cols = np.mgrid[0:height, 0:width] + 0.5
    return np.hypot((rows - height / 2) / height, (cols - width / 2) / width) <= np.sqrt(share / np.pi)


def windows_as_read(windows):
    """(number, centred, off-centre) of house_windows' houses, the off-centre window stored as a 16-bit band."""
    for number, centred, (off_image, off_truth), band_seed in windows:
        yield number, centred, (single_band_16bit(off_image, np.random.default_rng(band_seed)), off_truth)


def realworld_houses(folder: Path):
    """(source, name, gsd, centred, off-centre) per footprint of one ../shared/realworld set."""
    facts = json.loads((folder / "buildings.json").read_text())
    gsd = float(facts["image_gsd_m"])
    image = read_image(folder / "image.tif")
    instances = cv2.imread(str(folder / "footprint_instances.png"), cv2.IMREAD_UNCHANGED)
    names = [building["name"] for building in facts["buildings"]]
    rng = np.random.default_rng([SEED, len(names)])
    for number, centred, off in windows_as_read(house_windows(image, instances, range(1, len(names) + 1), rng,
                                                              allow_outside=True)):
        yield folder.name, names[number - 1], gsd, centred, off


def held_out_houses(root: Path, limit: int | None):
    """(source, name, gsd, centred, off-centre) per house of the held-out sources' tiles, at most ``limit`` a
    source (every n-th in tile order)."""
    for source in HELD_OUT_SOURCES:
        houses = []
        for tile, (_, image, mask, gsd) in enumerate(tiles(root, [source])):
            labels, numbers = house_labels(mask, gsd)
            rng = np.random.default_rng([SEED, tile])
            houses += [(source, f"{tile}:{number}", gsd, centred, off)
                       for number, centred, off in windows_as_read(house_windows(image, labels, numbers, rng))]
        step = max(1, len(houses) // limit) if limit else 1
        yield from houses[::step][:limit]


def real_houses(limit: int | None = DEFAULT_LIMIT, realworld: Path = SHARED / "realworld",
                realworld_train: Path = SHARED / "realworld-train"):
    """Every house this bench reads: the realworld sets' (all) and the held-out sources' (``limit`` each)."""
    for name in REALWORLD_SETS:
        if (realworld / name / "buildings.json").is_file():
            yield from realworld_houses(realworld / name)
    if (realworld_train / "index.csv").is_file():
        yield from held_out_houses(realworld_train, limit)


WAYS = ("centred, GSD given", "centred, no GSD", "off-centre 16-bit grey, no GSD")


def cases(house):
    """(way, image, truth, gsd) of one house, one per WAYS."""
    _, _, gsd, (image, truth), (off_image, off_truth) = house
    return ((WAYS[0], image, truth, gsd), (WAYS[1], image, truth, None), (WAYS[2], off_image, off_truth, None))


def read_houses(roofnet, houses) -> list[dict]:
    """Each house's IoU per way, with the no-look baseline's."""
    rows = []
    for house in houses:
        source, name = house[:2]
        row = {"source": source, "name": name}
        for way, image, truth, gsd in cases(house):
            try:
                found = centre_buildings(roofnet, [image], [gsd], strict=False)[0].mask
            except EngineError:  # no building found at the centre: the house is missed, IoU 0
                found = np.zeros(truth.shape, bool)
            row[way] = round(iou(found, truth), 4)
            row[f"{way}: baseline"] = round(iou(centred_disc(truth.shape), truth), 4)
        rows.append(row)
    return rows


def summary(values) -> dict:
    values = np.array(values, float)
    return {"count": len(values), "mean_iou": float(values.mean()), "p10_iou": float(np.percentile(values, 10))}


def tables(rows: list[dict]) -> dict:
    """source -> way -> {"reading": summary, "baseline": summary}, with an "all" source."""
    sources = list(dict.fromkeys(row["source"] for row in rows)) + ["all"]
    return {source: {way: {kind: summary([row[way + suffix] for row in rows if source in ("all", row["source"])])
                           for kind, suffix in (("reading", ""), ("baseline", ": baseline"))}
                     for way in WAYS} for source in sources}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--roof-checkpoint", help="the roof network (default: the bundled one)")
    parser.add_argument("--limit", type=int, default=DEFAULT_LIMIT, help="houses per held-out source")
    parser.add_argument("--out", default="runs/real_crops", help="the folder for real_crops.json")
    parser.add_argument("--realworld", default=str(SHARED / "realworld"))
    parser.add_argument("--realworld-train", default=str(SHARED / "realworld-train"))
    args = parser.parse_args(argv)
    roofnet = load_roofnet(args.roof_checkpoint)
    rows = read_houses(roofnet, real_houses(args.limit, Path(args.realworld), Path(args.realworld_train)))
    summaries = tables(rows)
    print(f"roof network: {args.roof_checkpoint or 'bundled default'}\n\n| source | way | houses | mean IoU | p10 | "
          f"centred disc ({BASELINE_SHARE:.0%}): mean, p10 |\n| --- | --- | --- | --- | --- | --- |")
    for source, ways in summaries.items():
        for way, figures in ways.items():
            reading, baseline = figures["reading"], figures["baseline"]
            print(f"| {source} | {way} | {reading['count']} | {reading['mean_iou']:.3f} | {reading['p10_iou']:.3f} "
                  f"| {baseline['mean_iou']:.3f}, {baseline['p10_iou']:.3f} |")
    out = Path(args.out) / "real_crops.json"
    with atomic_path(out) as path:
        path.write_text(json.dumps({"roof_checkpoint": str(args.roof_checkpoint or "bundled default"), "seed": SEED,
                                    "limit": args.limit, "tables": summaries, "per_house": rows}, indent=1))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
