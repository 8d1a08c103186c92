"""Does a learned correction of the shadow reader's heights beat the reader? (docs/results.md, heights)

    python -m aim2pc_addon.datagen --count 900 --seed 51 --workers 2 --threads 1 --points 200 --samples 8 \\
        --whole-shadow --out data/heights_train                         # the training set (nadir)
    python -m bench.experiments.height_correction --train data/heights_train \\
        [--test data/heights_heldout] [--out runs/height_correction] [--write engine/models/aim2pc/height_correction.pt]

The geometric reader (``engine.heights.shadows.read_shadow``, each building read with its neighbours'
footprints as ``batch`` reads it) is right to half a metre for most buildings and metres off for a minority
(a mansard's break taken for its eave, a shed's high wall, a flat roof given the default's rise). This asks
whether what the reading and the crop show can tell those apart: a model learns the reader's error (true
minus read, eave and top) from features of the reading (eave, top, their uncertainties, rays, the top's
cue, the slope), of the roof as seen (its shading's spread and brightness against the ground, and the pitch
and rise its faces' shading shows, ``engine.heights.rise``) and of the footprint (area, half span,
compactness), with the sun's elevation. Two models: ridge
regression (closed form) and a small MLP (torch, 2 x 64, Huber loss; the mean of five seeds); the ridge's
strength and the MLP's steps are chosen on a validation fifth of the training set, never on the test set; the test set is read
once, with the choice. Printed: eave and top RMSE, bias and median absolute error of the reader and of
each corrected reading, on validation and test, per roof type on test. Features are cached in OUT.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from bench.results.heights import neighbour_footprints, read_building

ENSEMBLE = 5


def building_features(rgb, mask, gsd: float, meta: dict, roofnet) -> np.ndarray | None:
    """The reading's and the crop's features (``engine.heights.correction.FEATURES``) of one generated
    building read as batch reads it (the shading by ``roofnet``), or None where no shadow was read."""
    from engine.heights.correction import correction_features
    from engine.heights.shadows import Sun, read_shadow
    from engine.heights.rise import read_roof_rise

    sun = Sun(meta["sun_azimuth_deg"], meta["sun_elevation_deg"])
    reading = read_shadow(rgb, mask, gsd, sun, others=neighbour_footprints(meta, mask.shape))
    if reading.reason is not None:
        return None
    return correction_features(reading, rgb, mask, gsd, sun.elevation_deg, read_roof_rise(rgb, mask, gsd, sun, roofnet))


def table(folder: Path, cache: Path) -> dict:
    """Features, truth and names of every building of a generator folder whose shadow was read (cached, with
    the feature list it was read with: another list reads it again)."""
    from engine.heights.correction import FEATURES

    if cache.is_file():
        with np.load(cache, allow_pickle=False) as arrays:
            if "features" in arrays.files and arrays["features"].tolist() == list(FEATURES):
                return {key: arrays[key] for key in arrays.files if key != "features"}
    from engine.nets.checkpoints import load_roofnet

    roofnet = load_roofnet()
    rows, truth, names, roofs = [], [], [], []
    started = time.monotonic()
    for path in sorted(folder.glob("meta/*.json")):
        meta = json.loads(path.read_text())
        rgb, mask = read_building(folder, meta)
        found = building_features(rgb, mask, meta["gsd_m"], meta, roofnet)
        if found is not None:
            rows.append(found)
            truth.append([meta["levels"]["eave_m"], meta["levels"]["top_m"]])
            names.append(meta["name"])
            roofs.append(meta["roof"])
    print(f"{folder}: {len(rows)} buildings read in {time.monotonic() - started:.0f} s")
    data = {"x": np.array(rows, np.float64), "y": np.array(truth, np.float64), "names": np.array(names),
            "roofs": np.array(roofs)}
    cache.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cache, features=np.array(FEATURES), **data)
    return data


def ridge(x, y, strength: float):
    mean, scale = x.mean(axis=0), x.std(axis=0) + 1e-9
    z = np.column_stack([(x - mean) / scale, np.ones(len(x))])
    penalty = strength * np.eye(z.shape[1])
    penalty[-1, -1] = 0.0
    weights = np.linalg.solve(z.T @ z + penalty, z.T @ y)
    return lambda new: np.column_stack([(new - mean) / scale, np.ones(len(new))]) @ weights


def ensemble(x, y, steps: int, members: int = ENSEMBLE):
    """The mean of ``members`` MLPs trained alike from different seeds (one seed's 300 steps are noisy), and
    their (mean, scale, networks)."""
    models = [mlp(x, y, steps, seed) for seed in range(members)]
    predict = lambda new: np.mean([model(new) for model in models], axis=0)  # noqa: E731
    predict.parts = (models[0].parts[0], models[0].parts[1], [model.parts[2] for model in models])
    return predict


def mlp(x, y, steps: int, seed: int = 0):
    import torch

    from engine.heights.correction import networks, standardised

    torch.manual_seed(seed)
    mean, scale = x.mean(axis=0), x.std(axis=0) + 1e-9
    net = networks(1, x.shape[1])[0]
    inputs = torch.tensor(standardised(x, mean, scale), dtype=torch.float32)
    targets = torch.tensor(y, dtype=torch.float32)
    optimiser = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-2)
    for _ in range(steps):
        optimiser.zero_grad()
        loss = torch.nn.functional.huber_loss(net(inputs), targets, delta=1.0)
        loss.backward()
        optimiser.step()

    def predict(new):
        with torch.no_grad():
            return net(torch.tensor(standardised(new, mean, scale), dtype=torch.float32)).numpy().astype(np.float64)
    predict.parts = (mean, scale, net)
    return predict


def write_checkpoint(path: Path, model, names, steps: int) -> None:
    """The chosen ensemble as data (tensors, lists, numbers), atomically: what HeightCorrection loads."""
    import torch

    from engine.core.files import atomic_path
    from engine.heights.correction import FEATURES

    mean, scale, nets = model.parts
    data = {"features": list(FEATURES), "mean": torch.tensor(mean), "scale": torch.tensor(scale),
            "members": [net.state_dict() for net in nets], "steps": steps,
            "trained_on": {"buildings": len(names), "first": str(names[0]), "last": str(names[-1])}}
    with atomic_path(path) as temporary:
        torch.save(data, temporary)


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
    parser.add_argument("--train", type=Path, nargs="+", required=True, help="generator folders to train on")
    parser.add_argument("--test", type=Path, help="the held-out set, read after the choice (leave it out while "
                                                  "choosing: it is read once, with the final choice)")
    parser.add_argument("--out", type=Path, default=Path("runs/height_correction"))
    parser.add_argument("--write", type=Path, help="also write the chosen MLP ensemble, trained on the whole "
                                                   "training set, here (engine/models/aim2pc/height_correction.pt: "
                                                   "its sha256 goes into the pipeline's model_index.json)")
    args = parser.parse_args(argv)
    parts = [table(folder, args.out / f"train_{folder.name}.npz") for folder in args.train]
    train = {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}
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
    for steps in (100, 200, 300, 500, 1000, 3000):
        model = ensemble(train["x"][fit], residual[fit], steps)
        corrected = reading[held] + model(train["x"][held])
        candidates[("mlp", steps)] = rmse(corrected, train["y"][held])
        print(f"  mlp x{ENSEMBLE} {steps:5d} steps: {scores(corrected, train['y'][held])}")
    (kind, setting), best = min(candidates.items(), key=lambda item: item[1])
    print(f"chosen on validation: {kind} {setting} (RMSE over eave and top {best:.2f} m, reader "
          f"{rmse(reading[held], train['y'][held]):.2f} m)")
    model = (ridge(train["x"], residual, setting) if kind == "ridge" else ensemble(train["x"], residual, setting))
    if args.write:
        if kind != "mlp":
            raise SystemExit("the ridge was chosen: engine.heights.correction takes an MLP ensemble")
        write_checkpoint(args.write, model, train["names"], setting)
        from engine.nets.checkpoints import record_file

        recorded = record_file(args.write)  # a pipeline folder's file: its index takes the new sha256
        print(f"wrote {args.write}" + (f" (the {recorded} of the pipeline beside it)" if recorded else ""))
    if args.test is None:
        return 0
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
