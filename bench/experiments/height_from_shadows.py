"""Do the shadows of the generated views teach absolute height? (docs/experiments/generated-data-study.md)

    bash bench/experiments/height_from_shadows.sh       (generates the two sets, then runs this)
    python -m bench.experiments.height_from_shadows --train data/height/synthetic_train_prepared \
        --train-source data/height/synthetic_train --test data/height/synthetic_test_prepared \
        --test-source data/height/synthetic_test [--steps 1000] [--out runs/height_from_shadows]

The roof network reads a roof's shape relative to its eaves and ridge; the
eave and top heights in metres come from the user. This asks whether a
generated view holds them: two small CNNs (``HeightReader``), trained alike
from scratch on the generated training set, read a building's eave and top
heights in metres:

- "view": the letterboxed photo (with its shadows) and the rendered mask;
- "footprint": the mask alone, its size and shape (a pitched roof's rise
  follows its width), the control for what the outline alone tells.

Both are given their input's scale (metres per pixel), as a georeferenced
image gives it, and read heights in pixels of their input, which the scale
turns into metres. The settings are fixed here, not chosen on the test set.
On the held-out set: the mean absolute error of eave and top in metres, of
each network and of the training set's median (a constant), over all, per sun
elevation band, where the eaves' shadow ends inside the crop, and per roof
type, and the paired difference view minus footprint with a 95 % bootstrap
interval over the buildings (one training seed: it omits training's own
noise). Each trained network is kept in OUT (KIND.pt, weights only, with the
buildings and settings it was trained on) and reused by a re-run on the same;
the figures go to OUT/report.json. The readers are not told the sun's
elevation, so a shadow's length alone leaves the height uncertain by the
ratio of the steepest to the flattest sun's cotangent.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


from engine.training.statistics import paired
from engine.data.dataset import PreparedDataset
from engine.errors import EngineError
from engine.core.masks import read_mask
from engine.core.files import atomic_path
from engine.training.roofnet import augment, load_split
from engine.nets.roofnet import IMAGE_MEAN, IMAGE_STD
from engine.training.loop import learning_rate

RESOLUTION = 112  # the roof network's working size
INPUTS = {"view": 4, "footprint": 1}  # channels: RGB and mask, or the mask alone
SUN_BANDS_DEG = ((20, 35), (35, 50), (50, 70))
TRAINING = {"batch_size": 32, "lr": 1e-3, "seed": 0}  # fixed before any test figure was seen


class HeightReader(nn.Module):
    """Image (B, C, R, R) and log metres per pixel (B,) to [eave, top] in metres (B, 2).

    Five stride-2 levels, global mean and max pooling, and a small MLP that
    also sees the scale; it reads the eave height and the rise above it in
    input pixels (both positive), which the scale turns into metres.
    """

    def __init__(self, channels: int, widths=(32, 64, 96, 128, 160)):
        super().__init__()
        layers, c_in = [], channels
        for width in widths:
            layers += [nn.Conv2d(c_in, width, 3, stride=2, padding=1, bias=False), nn.GroupNorm(8, width), nn.SiLU(),
                       nn.Conv2d(width, width, 3, padding=1, bias=False), nn.GroupNorm(8, width), nn.SiLU()]
            c_in = width
        self.features = nn.Sequential(*layers)
        self.read = nn.Sequential(nn.Linear(2 * c_in + 1, 128), nn.SiLU(), nn.Linear(128, 2))

    def forward(self, image: torch.Tensor, log_scale: torch.Tensor) -> torch.Tensor:
        x = self.features(image)
        pooled = torch.cat([x.mean((2, 3)), x.amax((2, 3)), log_scale[:, None]], 1)
        eave_px, rise_px = self.read(pooled).clamp(-10.0, 10.0).exp().unbind(1)
        scale = log_scale.exp()
        return torch.stack([eave_px * scale, (eave_px + rise_px) * scale], 1)


def load_heights(prepared, source) -> dict:
    """The roof network's tensors of every building of ``prepared`` (engine.training.roofnet.load_training_set) with, from
    ``source``'s meta files: eave and top in metres, metres per pixel at RESOLUTION, roof type, sun elevation,
    and whether the eaves' shadow ends inside the crop (its length, eave / tan(elevation), at most the
    rendered mask's least distance to the crop's edge)."""
    names, rows = PreparedDataset(prepared, split=None).names, load_split(prepared, None)
    targets, scales, roofs, suns, shadow_in_crop = [], [], [], [], []
    for name in names:
        path = Path(source) / "meta" / f"{name}.json"
        if not path.is_file():
            raise SystemExit(f"error: {path} is missing: --train-source/--test-source must be the generated folder "
                             f"that {prepared} was prepared from")
        try:
            meta = json.loads(path.read_text())
            levels, gsd, crop, elevation = meta["levels"], meta["gsd_m"], meta["crop"], meta["sun_elevation_deg"]
        except (ValueError, KeyError) as error:
            raise SystemExit(f"error: {path} is not a generator's meta file ({error}): "
                             "generate the set again") from None
        rows_in, cols_in = np.nonzero(read_mask(Path(source) / "masks" / f"{name}.png"))  # refuses an empty one
        if meta["off_nadir_deg"]:
            raise SystemExit(f"error: {name} is seen off nadir, where the mask's lean shows the height too: "
                             "generate the sets without --off-nadir")
        targets.append([levels["eave_m"], levels["top_m"]])
        scales.append(gsd * max(crop["width"], crop["height"]) / RESOLUTION)
        roofs.append(meta["roof"])
        suns.append(elevation)
        margin_px = min(rows_in.min(), cols_in.min(), crop["height"] - 1 - rows_in.max(),
                        crop["width"] - 1 - cols_in.max())
        shadow_in_crop.append(bool(levels["eave_m"] / math.tan(math.radians(elevation)) <= margin_px * gsd))
    rows.update(target=torch.tensor(targets, dtype=torch.float32),
                log_scale=torch.tensor(scales, dtype=torch.float32).log())
    return {"names": names, "roofs": roofs, "sun_elevation_deg": suns, "shadow_in_crop": shadow_in_crop,
            "rows": rows}


def reader_inputs(image: torch.Tensor, mask: torch.Tensor, kind: str) -> torch.Tensor:
    """A HeightReader's input at RESOLUTION from letterboxed images (B, 3, S, S) in [0, 1] and masks."""
    size = (RESOLUTION, RESOLUTION)
    mask = F.interpolate(mask.float(), size=size, mode="area")
    if kind == "footprint":
        return mask
    return torch.cat([(F.interpolate(image, size=size, mode="area") - IMAGE_MEAN) / IMAGE_STD, mask], 1)


def train_reader(rows: dict, kind: str, steps: int, batch_size: int = TRAINING["batch_size"],
                 lr: float = TRAINING["lr"], seed: int = TRAINING["seed"], progress: bool = True) -> HeightReader:
    """One HeightReader trained on ``rows`` with the roof network's augmentation (flips and quarter turns turn
    the shadows with the pixels; colour, grey and stretched bands), L1 on eave and top in metres."""
    torch.manual_seed(seed)
    model = HeightReader(INPUTS[kind])
    optimiser = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    pixels = {key: rows[key] for key in ("image", "mask", "relative", "downhill", "roof")}
    started = time.monotonic()
    for step in range(steps):
        generator = torch.Generator().manual_seed(seed * 1_000_003 + step)
        indices = torch.randint(0, len(rows["target"]), (batch_size,), generator=generator)
        batch = augment({key: value[indices] for key, value in pixels.items()}, generator)
        for group in optimiser.param_groups:
            group["lr"] = learning_rate(step, steps, lr, min(100, steps // 10))
        read = model(reader_inputs(batch["image"], batch["mask"], kind), rows["log_scale"][indices])
        loss = (read - rows["target"][indices]).abs().mean()
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()
        if progress and (step + 1) % 200 == 0:
            print(f"  {kind}: step {step + 1}/{steps}, L1 {loss.item():.2f} m, {time.monotonic() - started:.0f} s",
                  flush=True)
    return model.eval()


@torch.no_grad()
def read_heights(model: HeightReader, rows: dict, kind: str, batch_size: int = 64) -> np.ndarray:
    """[eave, top] in metres (N, 2) read from every row, unaugmented."""
    out = []
    for start in range(0, len(rows["target"]), batch_size):
        part = slice(start, start + batch_size)
        image = rows["image"][part].float() / 255.0
        out.append(model(reader_inputs(image, rows["mask"][part], kind), rows["log_scale"][part]))
    return torch.cat(out).numpy()


def trained_reader(out: Path, names: list, rows: dict, kind: str, steps: int, progress: bool):
    """The network in OUT/KIND.pt if one was trained there on the same buildings with the same settings
    (reused: True), else trained and saved (reused: False)."""
    path = out / f"{kind}.pt"
    settings = {"steps": steps, **TRAINING}
    if path.is_file():
        saved = torch.load(path, map_location="cpu", weights_only=True)
        if saved.get("names") == names and saved.get("settings") == settings:
            model = HeightReader(INPUTS[kind])
            model.load_state_dict(saved["model"])
            return model.eval(), True
    model = train_reader(rows, kind, steps, progress=progress, **TRAINING)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as temporary:
        torch.save({"model": model.state_dict(), "names": names, "settings": settings}, temporary)
    return model, False


def errors_table(means: dict, counts: dict) -> list[str]:
    """Markdown rows: per group of buildings, each reader's mean absolute eave and top error in metres."""
    labels = next(iter(means.values()))
    lines = ["| buildings | n | " + " | ".join(f"{label}: eave, top (m)" for label in labels) + " |",
             "| --- | --- | " + " | ".join("---" for _ in labels) + " |"]
    for group, by_reader in means.items():
        cells = [f"{eave:.2f}, {top:.2f}" for eave, top in by_reader.values()]
        lines.append(f"| {group} | {counts[group]} | " + " | ".join(cells) + " |")
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--train", required=True, help="a prepared generated training set")
    parser.add_argument("--train-source", required=True, help="the generated folder it was prepared from (meta/)")
    parser.add_argument("--test", required=True, help="a prepared held-out generated set")
    parser.add_argument("--test-source", required=True)
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--out", default="runs/height_from_shadows")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    out = Path(args.out)
    try:
        train, test = load_heights(args.train, args.train_source), load_heights(args.test, args.test_source)
    except EngineError as error:  # an unprepared folder, an unreadable or empty mask
        raise SystemExit(f"error: {error}") from None
    truth = test["rows"]["target"].numpy()
    median = train["rows"]["target"].median(0).values.numpy()
    reads, reused = {"training median": np.broadcast_to(median, truth.shape)}, {}
    for kind in INPUTS:
        model, reused[kind] = trained_reader(out, train["names"], train["rows"], kind, args.steps, not args.quiet)
        reads[kind] = read_heights(model, test["rows"], kind)
    errors = {label: np.abs(read - truth) for label, read in reads.items()}
    sun = np.array(test["sun_elevation_deg"])
    roofs = np.array(test["roofs"])
    groups = {"all": np.ones(len(truth), bool)}
    groups.update({f"sun {low}-{high} deg": (sun >= low) & (sun < high) for low, high in SUN_BANDS_DEG})
    groups["eave shadow ends in the crop"] = np.array(test["shadow_in_crop"])
    groups.update({roof: roofs == roof for roof in sorted(set(test["roofs"]))})
    groups = {group: chosen for group, chosen in groups.items() if chosen.any()}
    means = {group: {label: e[chosen].mean(0).tolist() for label, e in errors.items()}
             for group, chosen in groups.items()}
    differences = {level: paired(errors["footprint"][:, i], errors["view"][:, i])
                   for i, level in enumerate(("eave", "top"))}
    print(f"Absolute heights read on {len(truth)} held-out generated buildings ({len(train['names'])} to train, "
          f"{args.steps} steps each): mean absolute error in metres")
    print("\n".join(errors_table(means, {group: int(chosen.sum()) for group, chosen in groups.items()})))
    for level, value in differences.items():
        low, high = value["interval_95"]
        print(f"view - footprint, {level} error: {value['b_minus_a']:+.2f} m [{low:+.2f}, {high:+.2f}]")
    report = {"steps": args.steps, **TRAINING, "train": str(args.train), "test": str(args.test), "reused": reused,
              "training_median_m": median.tolist(), "view_minus_footprint": differences,
              "mean_absolute_error_m": means,
              "per_building": [{"name": name, "roof": roof, "sun_elevation_deg": elevation,
                                "shadow_in_crop": test["shadow_in_crop"][i], "truth_m": truth[i].tolist(),
                                **{label: reads[label][i].tolist() for label in INPUTS}}
                               for i, (name, roof, elevation) in enumerate(zip(test["names"], test["roofs"], sun))]}
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "report.json") as temporary:
        temporary.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
