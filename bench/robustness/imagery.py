"""The automatic mask on the imagery users bring, and the refusal of images with no building.

    python -m bench.robustness.imagery --data data/roofgraph --roof-checkpoint CKPT [--out runs/imagery]
        [--limit N] [--label-tables]

One roof network (``--roof-checkpoint``, default the bundled one) finds the building at the centre
(``engine.roof.reading.centre_buildings``, as ``segment`` and ``reconstruct`` do) on fixed inputs, the same for
every network (fixed seeds), so two runs compare row by row. An image is refused where no building is found at
its centre, or where the found one's presence is under a threshold; every figure is given at two: the network's
own (``config.presence_threshold``, what ``reconstruct`` does with it) and the one this bench's rule picks from
its presences on the clean validation split (the highest 0.01 step refusing at most VALIDATION_REFUSALS of
it; a network's own comes from engine.training.presence). A refused building's IoU counts 0.
``python -m bench.robustness.presence_sweep OUT/imagery.json`` gives the refusals at other thresholds. The sets:

- the validation split of a prepared RoofGraphDataset under each of DEGRADATIONS (made of the prepared
  224-pixel square; the target is its label mask, turned with the image for the rotated sun): the mask IoU's
  mean and 10th percentile and the share of buildings refused (wrongly: each has one). ``--label-tables`` adds,
  per degradation but the rotated sun (its truth cloud would have to
  turn too), the reconstruction with the label masks (engine.training.evaluate: F@0.001, CD, F@0.02);
- the held-out sources of ``../shared/realworld-train`` (engine.data.realworld.HELD_OUT_SOURCES), one crop per
  whole building (``building_crops``), per source;
- the bundled example's variants (bench.results.mask_robustness: grey, 16-bit, smaller), read from files;
- ``../shared/realworld/ign_bresse``'s houses: its crops with their masks, and a 60 m window of the
  0.3 m orthophoto centred on each house with the GSD given (the footprint rasterised as the target);
- real single-house crops (bench.results.real_crops: the houses of ``../shared/realworld`` and of the held-out
  sources, ``--real-crops`` of each, centred and off-centre), per source and way, beside the no-look centred disc
  (its presence counted 1);
- no-building images: NEGATIVES generated ones of each kind (engine.data.realworld.synthetic_negatives) and
  NEGATIVES crops of the real tiles with no building near their centre (``negative_crops``, any source): the
  share refused (all should be).

Each image's IoU and presence are in the JSON, to try other thresholds without the network.

It prints the tables and writes them, with every building's IoU, to OUT/imagery.json (atomically).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import cv2
import numpy as np

from bench.results.mask_robustness import EXAMPLE, EXAMPLE_MASK, variants
from bench.results.real_crops import DEFAULT_LIMIT, WAYS, cases, centred_disc, iou, real_houses
from engine.core.files import atomic_path
from engine.core.imaging import read_image, square_crop, to_rgb8
from engine.core.masks import read_mask
from engine.data.dataset import PreparedDataset
from engine.data.realworld import HELD_OUT_SOURCES, building_crops, negative_crops, synthetic_negatives
from engine.errors import EngineError
from engine.nets.checkpoints import load_roofnet
from engine.roof.reading import centre_buildings

REPO = Path(__file__).resolve().parents[2]
SHARED = REPO.parent / "shared"
SEED = 0
DEGRADATIONS = ("none", "GSD x2", "GSD x4", "GSD x6", "grey", "16-bit", "JPEG 30", "rotated sun", "haze")
# A sensor's blur, as a Gaussian's sigma in coarse pixels, before it samples the scene at a coarser GSD.
SENSOR_BLUR = 0.5
# 16-bit: each band's 8-bit value times a gain drawn from GAINS, plus an offset drawn from OFFSETS (a dark,
# narrow range in a 16-bit file, as satellite products store 11- or 12-bit data), stretched back by to_rgb8.
GAINS, OFFSETS = (4.0, 200.0), (0.0, 5000.0)
JPEG_QUALITY = 30
# Haze: the photo mixed with a bright, bluish airlight by this share.
HAZE, AIRLIGHT = 0.4, (205.0, 212.0, 225.0)
NEGATIVES = 50  # of each family: generated, and real-tile crops with no building near the centre
REAL_NEGATIVES = "real tiles, no building near the centre"  # the no-building set of real crops, by name
NO_LOOK = "the centred disc, no look"  # the real crops' no-look baseline rows end so
IGN_WINDOW_M = 60.0
VALIDATION_REFUSALS = 0.005  # the share of the clean validation split a presence threshold may refuse


def degrade(name: str, image: np.ndarray, mask: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """A prepared square (RGB uint8) and its label mask as one DEGRADATIONS entry sees them."""
    size = image.shape[0]
    if name == "none":
        return image, mask
    if name.startswith("GSD x"):
        factor = int(name.removeprefix("GSD x"))
        blurred = cv2.GaussianBlur(image, (0, 0), SENSOR_BLUR * factor)
        coarse = cv2.resize(blurred, (size // factor, size // factor), interpolation=cv2.INTER_AREA)
        return cv2.resize(coarse, (size, size), interpolation=cv2.INTER_LINEAR), mask
    if name == "grey":
        grey = image.astype(np.float64) @ rng.dirichlet((1.0, 1.0, 1.0))
        return np.repeat(np.clip(grey.round(), 0, 255).astype(np.uint8)[..., None], 3, axis=2), mask
    if name == "16-bit":
        wide = image.astype(np.float64) * rng.uniform(*GAINS) + rng.uniform(*OFFSETS)
        return to_rgb8(np.moveaxis(wide.round().astype(np.uint16), -1, 0)), mask
    if name == "JPEG 30":
        _, data = cv2.imencode(".jpg", image[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        return cv2.imdecode(data, cv2.IMREAD_COLOR)[..., ::-1].copy(), mask
    if name == "rotated sun":  # a quarter turn and a mirror: the shadows fall to another side
        return np.ascontiguousarray(np.fliplr(np.rot90(image))), np.ascontiguousarray(np.fliplr(np.rot90(mask)))
    if name == "haze":
        hazy = image.astype(np.float64) * (1 - HAZE) + np.array(AIRLIGHT) * HAZE
        return np.clip(hazy.round(), 0, 255).astype(np.uint8), mask
    raise ValueError(name)


def found_building(roofnet, image: np.ndarray, gsd: float | None = None):
    """What the reading finds at the centre, its presence not yet judged (None where it refuses the image
    for want of a building there)."""
    try:
        return centre_buildings(roofnet, [image], [gsd], min_presence=0.0)[0]
    except EngineError:
        return None


def refused(presence: float | None, threshold: float) -> bool:
    """Refused: no building at the centre (None), or one the network is unsure of."""
    return presence is None or presence < threshold


def read(roofnet, cases) -> dict:
    """(image, truth, gsd) cases -> each one's IoU (the found mask's, its presence not yet judged) and presence
    (None where no building was found at the centre)."""
    ious, presences = [], []
    for image, truth, gsd in cases:
        building = found_building(roofnet, image, gsd)
        presences.append(None if building is None else round(building.presence, 4))
        ious.append(0.0 if building is None else round(iou(building.mask, truth), 4))
    return {"ious": ious, "presences": presences}


def summary(readings: dict, threshold: float) -> dict:
    """A set's mask IoU (mean, 10th percentile; a refused image's counting 0) and refusals at ``threshold``."""
    kept = [0.0 if refused(p, threshold) else value for value, p in zip(readings["ious"], readings["presences"])]
    values = np.array(kept) if kept else np.zeros(1)
    count = sum(refused(p, threshold) for p in readings["presences"])
    return {"count": len(kept), "mean_iou": float(values.mean()), "p10_iou": float(np.percentile(values, 10)),
            "refused": count, "refused_share": count / max(1, len(kept))}


def presence_by_the_rule(presences: list[float | None]) -> float:
    """The presence threshold this bench picks for a network from its validation presences: the highest
    0.01 step that refuses at most VALIDATION_REFUSALS of them."""
    values = sorted(value for value in presences if value is not None)
    allowed = int(VALIDATION_REFUSALS * len(presences)) - (len(presences) - len(values))
    if allowed < 0 or not values:
        return 0.0
    return float(np.floor(values[min(allowed, len(values) - 1)] * 100) / 100)


def validation_cases(dataset, name: str):
    for index in range(len(dataset)):
        item = dataset[index]
        rng = np.random.default_rng([SEED, index])  # the same draws for every network and every run
        image, mask = degrade(name, item["image"], item["mask"].astype(bool), rng)
        yield image, mask, None


class DegradedDataset:
    """A prepared split whose photos one degradation has changed (for engine.training.evaluate)."""

    def __init__(self, dataset, name: str):
        self.dataset, self.name = dataset, name

    def __len__(self):
        return len(self.dataset)

    def __getitem__(self, index):
        item = dict(self.dataset[index])
        item["image"], _ = degrade(self.name, item["image"], item["mask"].astype(bool),
                                   np.random.default_rng([SEED, index]))
        return item


def label_tables(roof_checkpoint, dataset) -> dict:
    from engine.pipeline import ReconstructionPipeline
    from engine.training.evaluate import evaluate_pipeline

    pipeline = ReconstructionPipeline.from_checkpoints(None, roof_checkpoint)
    tables = {}
    for name in DEGRADATIONS:
        if name == "rotated sun":
            continue
        report = evaluate_pipeline(pipeline, DegradedDataset(dataset, name), masks="label")
        tables[name] = {key: report["model"][key] for key in ("f_0.001", "cd", "f_0.02")}
        print(f"| {name} | {tables[name]['f_0.001']:.3f} | {tables[name]['cd'] * 1000:.3f} | "
              f"{tables[name]['f_0.02']:.3f} |", flush=True)
    return tables


def ign_cases(folder: Path):
    """(name, crop image, crop mask, window image, window mask) per house of ign_bresse."""
    facts = json.loads((folder / "buildings.json").read_text())
    gsd = float(facts["image_gsd_m"])
    image = read_image(folder / "image.tif")
    instances = cv2.imread(str(folder / "footprint_instances.png"), cv2.IMREAD_UNCHANGED)
    side = int(round(IGN_WINDOW_M / gsd))
    for number, building in enumerate(facts["buildings"], start=1):
        name = building["name"]
        crop = read_image(folder / "crops" / f"{name}.png")
        crop_mask = read_mask(folder / "crops" / f"{name}_mask.png", crop.shape[:2])
        col, row = building["centroid_px"]
        top, left = int(round(row - side / 2)), int(round(col - side / 2))
        yield (name, crop, crop_mask, square_crop(image, top, left, side),
               square_crop(instances == number, top, left, side), gsd)


def table(title: str, rows: dict, thresholds: dict) -> dict:
    """Print a set's rows at each threshold; return their summaries (name -> threshold's name -> summary)."""
    names = list(thresholds)
    print(f"\n{title}\n\n| | images | " + " | ".join(f"mean IoU, p10, refused ({name} {value:.2f})"
                                                   for name, value in thresholds.items()) + " |")
    print("| --- | --- |" + " --- |" * len(names))
    out = {}
    for row, readings in rows.items():
        out[row] = {name: summary(readings, value) for name, value in thresholds.items()}
        cells = [f"{s['mean_iou']:.3f}, {s['p10_iou']:.3f}, {s['refused']} ({s['refused_share']:.1%})"
                 for s in out[row].values()]
        print(f"| {row} | {len(readings['ious'])} | " + " | ".join(cells) + " |", flush=True)
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="the prepared RoofGraphDataset (its val split)")
    parser.add_argument("--roof-checkpoint", help="the roof network (default: the bundled one)")
    parser.add_argument("--out", default="runs/imagery", help="the folder for imagery.json")
    parser.add_argument("--limit", type=int, help="the first LIMIT validation buildings only")
    parser.add_argument("--label-tables", action="store_true",
                        help="add the label-mask reconstruction per degradation (minutes each)")
    parser.add_argument("--realworld", default=str(SHARED / "realworld-train"))
    parser.add_argument("--ign", default=str(SHARED / "realworld" / "ign_bresse"))
    parser.add_argument("--real-crops", type=int, default=DEFAULT_LIMIT,
                        help="houses per held-out source in the real single-house crops")
    args = parser.parse_args(argv)
    roofnet = load_roofnet(args.roof_checkpoint)
    dataset = PreparedDataset(args.data, split="val", limit=args.limit)
    print(f"roof network: {args.roof_checkpoint or 'bundled default'}", flush=True)
    sets = {"validation": {name: read(roofnet, validation_cases(dataset, name)) for name in DEGRADATIONS}}
    realworld, ign = Path(args.realworld), Path(args.ign)
    if (realworld / "index.csv").is_file():
        crops = building_crops(realworld, HELD_OUT_SOURCES)
        sets["realworld_held_out"] = {source: read(roofnet, ((crop, mask, None) for s, crop, mask in crops
                                                             if s == source)) for source in HELD_OUT_SOURCES}
    with tempfile.TemporaryDirectory() as folder:
        truth, variant_cases = read_mask(EXAMPLE_MASK), []
        for index, (name, pixels) in enumerate(variants(cv2.imread(str(EXAMPLE))).items()):
            path = Path(folder) / f"{index}.png"
            cv2.imwrite(str(path), pixels)  # read back as reconstruct reads a file (the 16-bit stretch)
            image = read_image(path)
            sized = cv2.resize(truth.astype(np.uint8), image.shape[1::-1], interpolation=cv2.INTER_NEAREST) > 0
            variant_cases.append((name, image, sized))
        sets["example"] = {name: read(roofnet, [(image, sized, None)]) for name, image, sized in variant_cases}
    if (ign / "buildings.json").is_file():
        houses = list(ign_cases(ign))
        sets["ign_bresse"] = {"crops": read(roofnet, ((crop, mask, None) for _, crop, mask, _, _, _ in houses)),
                              f"{IGN_WINDOW_M:g} m windows, GSD given": read(
                                  roofnet, ((window, mask, gsd) for *_, window, mask, gsd in houses))}
    single_houses = list(real_houses(args.real_crops, ign.parent, realworld))
    if single_houses:
        sets["real_crops"] = {}
        for way in WAYS:
            chosen = [case for house in single_houses for case in cases(house) if case[0] == way]
            for source in dict.fromkeys(house[0] for house in single_houses):
                sets["real_crops"][f"{source}, {way}"] = read(roofnet, (case[1:] for case, house in
                                                                        zip(chosen, single_houses)
                                                                        if house[0] == source))
            sets["real_crops"][f"all, {way}: {NO_LOOK}"] = {
                "ious": [round(iou(centred_disc(truth.shape), truth), 4) for _, _, truth, _ in chosen],
                "presences": [1.0] * len(chosen)}
    negatives = {}
    for kind, image in synthetic_negatives(NEGATIVES, SEED):
        negatives.setdefault(kind, []).append(image)
    if (realworld / "index.csv").is_file():
        negatives[REAL_NEGATIVES] = [crop for _, crop in negative_crops(realworld, None, NEGATIVES, SEED)]
    sets["no_building"] = {kind: read(roofnet, ((image, np.zeros(image.shape[:2], bool), None) for image in images))
                           for kind, images in negatives.items()}

    thresholds = {"its own": float(roofnet.config.presence_threshold),
                  "the rule's": presence_by_the_rule(sets["validation"]["none"]["presences"])}
    report = {"roof_checkpoint": str(args.roof_checkpoint or "bundled default"), "seed": SEED,
              "thresholds": thresholds, "readings": sets}
    titles = {"validation": f"The validation split ({len(dataset)} buildings), the automatic mask per degradation",
              "realworld_held_out": "The held-out sources of realworld-train, one crop per whole building",
              "example": "The bundled example's variants",
              "ign_bresse": "ign_bresse's houses (b00..b04)",
              "real_crops": "Real single-house crops (bench.results.real_crops), per source and way",
              "no_building": "Images with no building (all should be refused; IoU means nothing here)"}
    report["tables"] = {name: table(titles[name], rows, thresholds) for name, rows in sets.items()}
    if args.label_tables:
        print("\nWith the label masks\n\n| degradation | F@0.001 | CD x 10^-3 | F@0.02 |\n| --- | --- | --- | --- |")
        report["label_tables"] = label_tables(args.roof_checkpoint, dataset)

    out = Path(args.out) / "imagery.json"
    with atomic_path(out) as path:
        path.write_text(json.dumps(report, indent=1))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
