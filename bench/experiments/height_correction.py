"""Does a learned correction of the shadow reader's heights beat the reader? (docs/results.md, heights)

    python -m aim2pc_addon.datagen --count 900 --seed 51 --workers 2 --threads 1 --points 200 --samples 8 \\
        --whole-shadow --out data/heights_train                         # the training set (nadir)
    python -m bench.experiments.height_correction --train data/heights_train \\
        --test data/heights_heldout [--out runs/height_correction]

The geometric reader (``engine.geo.shadows.read_shadow``, each building read with its neighbours'
footprints as ``batch`` reads it) is right to half a metre for most buildings and metres off for a minority
(a mansard's break taken for its eave, a shed's high wall, a flat roof given the default's rise). This asks
whether what the reading and the crop show can tell those apart: a model learns the reader's error (true
minus read, eave and top) from features of the reading (eave, top, their uncertainties, rays, the top's
cue, the slope), of the roof as seen (its shading's spread and brightness against the ground) and of the
footprint (area, half span, compactness), with the sun's elevation and the GSD. Two models: ridge
regression (closed form) and a small MLP (torch, 2 x 64, Huber loss); the ridge's strength and the MLP's
steps are chosen on a validation fifth of the training set, never on the test set; the test set is read
once, with the choice. Printed: eave and top RMSE, bias and median absolute error of the reader and of
each corrected reading, on validation and test, per roof type on test. Features are cached in OUT.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import cv2
import numpy as np

from bench.results.heights import neighbour_footprints, read_building

CUES = ("shadow", "prior")
FEATURES = ("eave", "top", "eave_sigma", "top_sigma", "rays", "slope_deg", "cue_shadow", "shading_spread",
            "roof_brightness", "area_m2", "half_span_m", "compactness", "sun_elevation_deg", "gsd_m", "default_rise")


def building_features(rgb, mask, gsd: float, meta: dict) -> dict | None:
    """The reading and the crop's features of one generated building, or None where no shadow was read."""
    from engine.geo.heights import default_roof_rise, roof_half_span
    from engine.geo.shadows import Sun, luminance, read_shadow

    reading = read_shadow(rgb, mask, gsd, Sun(meta["sun_azimuth_deg"], meta["sun_elevation_deg"]),
                          others=neighbour_footprints(meta, mask.shape))
    if reading.reason is not None:
        return None
    lum = luminance(rgb)
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8), iterations=max(1, round(0.5 / gsd))) > 0
    roof = lum[inner] if inner.sum() >= 10 else lum[mask]
    q1, median, q3 = np.percentile(roof, [25, 50, 75])
    ground = lum[~mask]
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    perimeter = sum(cv2.arcLength(c, True) for c in contours) * gsd
    area = float(mask.sum()) * gsd * gsd
    half_span = roof_half_span(mask, gsd)
    return {"eave": reading.eave, "top": reading.top, "eave_sigma": reading.eave_sigma,
            "top_sigma": reading.top_sigma, "rays": math.log(max(reading.rays, 1)),
            "slope_deg": reading.slope_deg or 0.0, "cue_shadow": float(reading.top_cue == "shadow"),
            "shading_spread": float((q3 - q1) / max(median, 1.0)),
            "roof_brightness": float(median / max(np.percentile(ground, 75), 1.0)),
            "area_m2": math.log(area), "half_span_m": half_span, "compactness": 4 * math.pi * area / perimeter ** 2,
            "sun_elevation_deg": meta["sun_elevation_deg"], "gsd_m": gsd, "default_rise": default_roof_rise(half_span)}


def table(folder: Path, cache: Path) -> dict:
    """Features, truth and names of every building of a generator folder whose shadow was read (cached)."""
    if cache.is_file():
        with np.load(cache, allow_pickle=False) as arrays:
            return {key: arrays[key] for key in arrays.files}
    rows, truth, names, roofs = [], [], [], []
    started = time.monotonic()
    for path in sorted(folder.glob("meta/*.json")):
        meta = json.loads(path.read_text())
        rgb, mask = read_building(folder, meta)
        found = building_features(rgb, mask, meta["gsd_m"], meta)
        if found is not None:
            rows.append([found[key] for key in FEATURES])
            truth.append([meta["levels"]["eave_m"], meta["levels"]["top_m"]])
            names.append(meta["name"])
            roofs.append(meta["roof"])
    print(f"{folder}: {len(rows)} buildings read in {time.monotonic() - started:.0f} s")
    data = {"x": np.array(rows, np.float64), "y": np.array(truth, np.float64), "names": np.array(names),
            "roofs": np.array(roofs)}
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache, **data)
    return data


def ridge(x, y, strength: float):
    mean, scale = x.mean(axis=0), x.std(axis=0) + 1e-9
    z = np.column_stack([(x - mean) / scale, np.ones(len(x))])
    penalty = strength * np.eye(z.shape[1])
    penalty[-1, -1] = 0.0
    weights = np.linalg.solve(z.T @ z + penalty, z.T @ y)
    return lambda new: np.column_stack([(new - mean) / scale, np.ones(len(new))]) @ weights


def mlp(x, y, steps: int, seed: int = 0):
    import torch

    torch.manual_seed(seed)
    mean, scale = x.mean(axis=0), x.std(axis=0) + 1e-9
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 64), torch.nn.SiLU(), torch.nn.Linear(64, 64),
                              torch.nn.SiLU(), torch.nn.Linear(64, y.shape[1]))
    inputs = torch.tensor((x - mean) / scale, dtype=torch.float32)
    targets = torch.tensor(y, dtype=torch.float32)
    optimiser = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-2)
    for _ in range(steps):
        optimiser.zero_grad()
        loss = torch.nn.functional.huber_loss(net(inputs), targets, delta=1.0)
        loss.backward()
        optimiser.step()

    def predict(new):
        with torch.no_grad():
            return net(torch.tensor((new - mean) / scale, dtype=torch.float32)).numpy().astype(np.float64)
    return predict


def scores(predicted, truth) -> str:
    error = predicted - truth
    parts = []
    for index, name in enumerate(("eave", "top")):
        e = error[:, index]
        parts.append(f"{name} {math.sqrt((e ** 2).mean()):5.2f} {e.mean():+5.2f} (med |e| {np.median(np.abs(e)):4.2f})")
    return "  ".join(parts)


def rmse(predicted, truth) -> float:
    return float(np.sqrt(((predicted - truth) ** 2).mean()))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.experiments.height_correction",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--train", type=Path, required=True)
    parser.add_argument("--test", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=Path("runs/height_correction"))
    args = parser.parse_args(argv)
    train = table(args.train, args.out / "train.npz")
    rng = np.random.default_rng(0)
    order = rng.permutation(len(train["x"]))
    held = order[: len(order) // 5]
    fit = order[len(order) // 5:]
    reading = train["x"][:, :2]
    residual = train["y"] - reading
    print(f"validation ({len(held)} of {len(order)} training buildings), reader: {scores(reading[held], train['y'][held])}")
    candidates = {}
    for strength in (0.1, 1.0, 10.0, 100.0):
        model = ridge(train["x"][fit], residual[fit], strength)
        corrected = reading[held] + model(train["x"][held])
        candidates[("ridge", strength)] = rmse(corrected, train["y"][held])
        print(f"  ridge {strength:6g}: {scores(corrected, train['y'][held])}")
    for steps in (300, 1000, 3000):
        model = mlp(train["x"][fit], residual[fit], steps)
        corrected = reading[held] + model(train["x"][held])
        candidates[("mlp", steps)] = rmse(corrected, train["y"][held])
        print(f"  mlp {steps:5d} steps: {scores(corrected, train['y'][held])}")
    (kind, setting), best = min(candidates.items(), key=lambda item: item[1])
    print(f"chosen on validation: {kind} {setting} (RMSE over eave and top {best:.2f} m, reader "
          f"{rmse(reading[held], train['y'][held]):.2f} m)")
    model = (ridge(train["x"], residual, setting) if kind == "ridge" else mlp(train["x"], residual, setting))
    test = table(args.test, args.out / "test.npz")
    read = test["x"][:, :2]
    corrected = read + model(test["x"])
    print(f"test ({len(read)} buildings read), reader:    {scores(read, test['y'])}")
    print(f"test, corrected ({kind} {setting}): {scores(corrected, test['y'])}")
    for roof in sorted(set(test["roofs"].tolist())):
        pick = test["roofs"] == roof
        print(f"  {roof:8s} {int(pick.sum()):3d}  reader {scores(read[pick], test['y'][pick])}   corrected "
              f"{scores(corrected[pick], test['y'][pick])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
