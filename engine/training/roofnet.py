"""Training the roof network on a prepared dataset (``python -m engine train-roof``).

Dense targets per letterboxed pixel, from the prepared layout's version-2
rasters: the building mask (BCE + Dice), the relative roof height
(h - eave) / (ridge - eave) and the downhill direction (L1 each, on the roof).
The eave and ridge are the RoofGraphDataset's construction constants
(engine.roof.prior), so the relative height is what is left of the roof's shape.
Every random choice of a step is drawn from a generator seeded by
(seed, step): a resumed run continues where it stopped. The learning curve
(validation mask IoU without a mask, roof height error and direction accuracy
with the label mask, on a fixed set of validation buildings) is logged
against CPU minutes every few minutes.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
import torch
import torch.nn.functional as F

from ..core.frame import EAVE_HEIGHT, RIDGE_HEIGHT
from ..core.imaging import STRETCH_PERCENTILES, letterbox_image, letterbox_mask
from ..data.dataset import PreparedDataset
from ..data.degrade import random_degradation
from ..errors import EngineError
from ..nets.checkpoints import load_roofnet, save_roofnet
from ..nets.device import resolve_device
from ..nets.config import RoofNetConfig
from ..nets.roofnet import RoofNet, network_inputs
from ..roof.reading import centre_component
from ..roof.truth import building_levels, relative_roof
from .loop import Session, Trainer, read_state, train
from .settings import RoofNetTraining, run_settings

MODEL_FILE = "roofnet.pt"
# The second framing of a real building for training (of its larger side, each side): a user's crop holds
# more of the surroundings than the dataset's tight one.
WIDE_MARGIN = 0.3
# Angle within which a predicted downhill direction counts as right: half the 45-degree bins of a roof's faces.
DIRECTION_TOLERANCE_DEGREES = 22.5


def load_split(data, split: str | None, limit: int | None = None) -> dict:
    """The roof network's tensors of a split (None: every building), in memory.

    image uint8, mask, relative height, downhill, roof, and the rise from eave
    to top in the building's normalised frame (over its radius, as CD and F
    measure it), the relative height's unit. The relative height is
    (h - eave) / (top - eave) with the building's own levels where it has them
    (a generated building), else the RoofGraphDataset's constants.
    """
    dataset = PreparedDataset(data, split=split, limit=limit)
    if len(dataset) == 0:
        raise EngineError(f"no {split or ''} buildings in {data}: prepare the dataset first (python -m engine prepare)")
    columns = {"image": [], "mask": [], "relative": [], "downhill": [], "roof": [], "rise": []}
    for item in dataset:
        if "roof_height" not in item:
            raise EngineError(f"{data} has no roof height rasters: run `python -m engine prepare` on it again")
        mask = item["mask"].astype(bool)
        height = item["roof_height"].astype(np.float32)
        columns["image"].append(torch.from_numpy(item["image"]).permute(2, 0, 1))
        columns["mask"].append(torch.from_numpy(mask)[None])
        columns["relative"].append(torch.from_numpy(relative_roof(item).astype(np.float32))[None])
        columns["downhill"].append(torch.from_numpy(item["roof_downhill"].astype(np.float32)).permute(2, 0, 1))
        columns["roof"].append(torch.from_numpy(mask & (height > 0))[None])
        eave, top = building_levels(item)
        columns["rise"].append(torch.tensor((top - eave) / float(item["radius"]), dtype=torch.float32))
    return {key: torch.stack(value) for key, value in columns.items()}


def load_training_set(data, extra_data=()) -> tuple[dict, int]:
    """The train split of ``data`` and every building of each ``extra_data`` folder, concatenated, and how
    many of the rows come from ``data`` (they come first)."""
    parts = [load_split(data, "train")] + [load_split(extra, None) for extra in extra_data]
    return {key: torch.cat([part[key] for part in parts]) for key in parts[0]}, len(parts[0]["image"])


def draw_indices(generator: torch.Generator, batch_size: int, base_count: int, total_count: int,
                 extra_share: float | None) -> torch.Tensor:
    """A batch's rows of the training set: uniform over all rows (``extra_share`` None), or each row from the
    extra data with probability ``extra_share`` and from ``data``'s train split otherwise."""
    if extra_share is None or base_count == total_count:
        return torch.randint(0, total_count, (batch_size,), generator=generator)
    from_extra = torch.rand(batch_size, generator=generator) < extra_share
    base = torch.randint(0, base_count, (batch_size,), generator=generator)
    extra = torch.randint(base_count, total_count, (batch_size,), generator=generator)
    return torch.where(from_extra, extra, base)


def augment(batch: dict, generator: torch.Generator) -> dict:
    """Per sample, one of the 8 flips and quarter turns (directions turned with the pixels) and a colour change.

    Colour: brightness and contrast, per-band gain, one sample in six turned
    grey and one in six stretched per band from its 2nd to 98th percentile,
    since real inputs can be single-band or 16-bit images that
    engine.core.imaging.to_rgb8 stretches so.
    """
    batch = {key: value.clone() for key, value in batch.items()}
    for i in range(len(batch["image"])):
        transpose, flip_col, flip_row = (torch.rand(3, generator=generator) < 0.5).tolist()
        for key in ("image", "mask", "relative", "downhill", "roof"):
            value = batch[key][i]
            if transpose:
                value = value.transpose(1, 2)
            if flip_col:
                value = value.flip(2)
            if flip_row:
                value = value.flip(1)
            batch[key][i] = value.clone()
        direction = batch["downhill"][i]
        if transpose:
            direction = direction[[1, 0]]
        if flip_col:
            direction = direction * torch.tensor([-1.0, 1.0])[:, None, None]
        if flip_row:
            direction = direction * torch.tensor([1.0, -1.0])[:, None, None]
        batch["downhill"][i] = direction
    image = batch["image"].float() / 255.0
    count = len(image)
    brightness = 0.75 + 0.5 * torch.rand(count, 1, 1, 1, generator=generator)
    contrast = 0.75 + 0.5 * torch.rand(count, 1, 1, 1, generator=generator)
    gain = 0.9 + 0.2 * torch.rand(count, 3, 1, 1, generator=generator)
    mean = image.mean(dim=(1, 2, 3), keepdim=True)
    image = ((image - mean) * contrast + mean) * brightness * gain
    grey = torch.rand(count, generator=generator) < 1 / 6
    image[grey] = image[grey].mean(dim=1, keepdim=True).expand(-1, 3, -1, -1)
    stretched = torch.rand(count, generator=generator) < 1 / 6
    if stretched.any():
        bands = image[stretched].clamp(0.0, 1.0)
        flat = bands.flatten(2)
        low, high = (torch.quantile(flat, q, dim=2)[..., None, None] for q in (STRETCH_PERCENTILES[0] / 100,
                                                                                STRETCH_PERCENTILES[1] / 100))
        image[stretched] = (bands - low) / (high - low).clamp_min(1e-3)
    batch["image"] = image.clamp(0.0, 1.0)
    return batch


def draw_batch(train: dict, generator: torch.Generator, batch_size: int, base_count: int, extra_share: float | None,
               mask_given: float, real: dict | None = None, real_share: float = 0.0, negative_share: float = 0.0,
               degrade: float = 0.0) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """One training batch as train-roof draws it: its augmented rows, which of them are generated, and which
    see their mask as an input (each with probability ``mask_given``; a negative row never does).

    With ``real`` (load_real_set), ``real_share`` and ``negative_share`` of the rows are its building and
    no-building crops, after the dataset's; they carry a mask and no roof. ``degrade``: each row's
    probability of engine.data.degrade's sensor chain."""
    real_count = round(batch_size * real_share) if real is not None else 0
    negative_count = round(batch_size * negative_share) if real is not None else 0
    indices = draw_indices(generator, batch_size - real_count - negative_count, base_count, len(train["image"]),
                           extra_share)
    rows = {key: value[indices] for key, value in train.items()}
    if real_count + negative_count:
        picked = torch.cat([pick(real["positive"], real_count, generator), pick(real["negative"], negative_count,
                                                                                generator)])
        rows = with_mask_only_rows(rows, real["image"][picked], real["mask"][picked])
    if degrade > 0.0:
        rows["image"] = degraded(rows["image"], generator, degrade)
    batch = augment(rows, generator)
    extra_rows = torch.cat([indices >= base_count, torch.zeros(real_count + negative_count, dtype=torch.bool)])
    negative_rows = torch.arange(len(extra_rows)) >= len(extra_rows) - negative_count
    return batch, extra_rows, (torch.rand(len(extra_rows), generator=generator) < mask_given) & ~negative_rows


def pick(rows: torch.Tensor, count: int, generator: torch.Generator) -> torch.Tensor:
    """``count`` of the indices ``rows``, drawn with replacement."""
    return rows[torch.randint(0, len(rows), (count,), generator=generator)]


def with_mask_only_rows(rows: dict, images: torch.Tensor, masks: torch.Tensor) -> dict:
    """``rows`` followed by rows that teach only the mask: no roof, so no height or direction loss."""
    count, size = len(images), images.shape[-2:]
    added = {"image": images, "mask": masks, "relative": torch.zeros(count, 1, *size),
             "downhill": torch.zeros(count, 2, *size), "roof": torch.zeros(count, 1, *size, dtype=torch.bool),
             "height_weight": torch.zeros(count)}
    return {key: torch.cat([value, added[key].to(value.dtype)]) for key, value in rows.items()}


def degraded(images: torch.Tensor, generator: torch.Generator, probability: float) -> torch.Tensor:
    """uint8 images (B, 3, S, S), each through engine.data.degrade's random chain with ``probability``."""
    chosen = (torch.rand(len(images), generator=generator) < probability).tolist()
    seeds = torch.randint(0, 2 ** 31, (len(images),), generator=generator).tolist()
    images = images.clone()
    for i in (i for i, yes in enumerate(chosen) if yes):
        image = images[i].permute(1, 2, 0).numpy()
        images[i] = torch.from_numpy(random_degradation(image, np.random.default_rng(seeds[i]))).permute(2, 0, 1)
    return images


def load_real_set(root, validation_count: int, seed: int = 0, user_crops: bool = False) -> tuple[dict, dict]:
    """The real tiles of ``root`` (laid out as ../shared/realworld-train) as letterboxed rows: training
    rows of every source but the held-out ones (their building crops, with ``user_crops`` also their houses
    cut as users cut them (engine.training.user_crops), then no-building crops of their tiles and drawn
    ones), and up to ``validation_count`` building crops of the held-out sources with as
    many no-building crops. Each: image uint8 (N, 3, S, S), mask bool (N, 1, S, S), and the indices of
    its ``positive`` and ``negative`` rows."""
    from ..data.realworld import HELD_OUT_SOURCES, building_crops, negative_crops, source_names, synthetic_negatives


    names = source_names(root)
    training_sources = [name for name in names if name not in HELD_OUT_SOURCES]
    held_out_sources = [name for name in names if name in HELD_OUT_SOURCES]
    if not training_sources or not held_out_sources:
        raise EngineError(f"--real-data {root}: its index.csv needs sources to train on and held-out ones "
                          f"({', '.join(HELD_OUT_SOURCES)}) to validate on; it has {', '.join(names) or 'none'}")

    def rows(buildings, negatives) -> dict:
        pairs = [(crop, mask) for _, crop, mask in buildings] + [(crop, np.zeros(crop.shape[:2], bool))
                                                                  for _, crop in negatives]
        images = [letterbox_image(crop)[0] for crop, _ in pairs]
        masks = [letterbox_mask(mask) for _, mask in pairs]
        count = len(buildings)
        return {"image": torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).contiguous(),
                "mask": torch.from_numpy(np.stack(masks))[:, None],
                "positive": torch.arange(count), "negative": torch.arange(count, len(pairs))}

    # framed as the dataset frames its buildings, and again with the wider context users' crops have
    buildings = building_crops(root, training_sources) + building_crops(root, training_sources, WIDE_MARGIN)
    if user_crops:
        from .user_crops import user_crops as cut_as_users

        buildings += cut_as_users(root, training_sources, seed)
    negatives = (negative_crops(root, training_sources, len(buildings) // 3, seed)
                 + synthetic_negatives(len(buildings) // 10, seed))
    held_out = building_crops(root, held_out_sources)
    held_out = held_out[::max(1, len(held_out) // max(1, validation_count))][:validation_count]
    held_out_negatives = (negative_crops(root, held_out_sources, len(held_out) // 2, seed + 1)
                          + synthetic_negatives(len(held_out) - len(held_out) // 2, seed + 1))
    return rows(buildings, negatives), rows(held_out, held_out_negatives)


def height_weights(rise: torch.Tensor, base_count: int, extra_height_weight: str) -> torch.Tensor:
    """Each training row's weight in the relative-height loss.

    "even": 1 everywhere. "rise": on the rows after ``base_count`` (the
    generated ones) the roof's rise over its mean there, so they keep their
    total weight but share it as the geometry does: the relative height is in
    units of the rise, so one error costs a generated shed (a rise of metres)
    about seven times what it costs a flat roof (a parapet), in CD and in
    metres alike (docs/experiments/generated-data-study.md).
    """
    weights = torch.ones(len(rise))
    if extra_height_weight == "rise" and len(rise) > base_count:
        extra = rise[base_count:]
        weights[base_count:] = extra / extra.mean().clamp_min(1e-6)
    return weights


def roof_losses(outputs: dict, batch: dict) -> dict:
    """Mask (BCE + Dice), relative height and downhill losses (L1) on the roof. ``batch["height_weight"]``
    (B,), where present, weighs each row's height error (height_weights)."""
    mask = batch["mask"].float()
    logits = outputs["mask"]
    probability = torch.sigmoid(logits)
    dice = 1 - (2 * (probability * mask).sum((1, 2, 3)) + 1) / (probability.sum((1, 2, 3)) + mask.sum((1, 2, 3)) + 1)
    roof = batch["roof"].float()
    area = roof.sum().clamp_min(1.0)
    height = (outputs["relative_height"] - batch["relative"]).abs()
    if "height_weight" in batch:
        height = height * batch["height_weight"].view(-1, 1, 1, 1)
    return {
        "mask": F.binary_cross_entropy_with_logits(logits, mask) + dice.mean(),
        "height": (height * roof).sum() / area,
        "downhill": ((outputs["downhill"] - batch["downhill"]).abs().sum(1, keepdim=True) * roof).sum() / area,
    }


def capped_step(model: RoofNet, inputs: torch.Tensor, batch: dict, extra_rows: torch.Tensor, cap: float) -> dict:
    """Leave in the parameters' .grad a batch's gradient with its generated rows' part capped; returns the losses.

    The dataset's rows and the generated rows (``extra_rows``) are passed
    apart, each with its own mean loss (roof_losses on its rows alone), and
    their gradients summed by their shares of the rows. Before that, the
    generated rows' gradient is scaled down to at most
    ``cap`` times the dataset rows' norm, so their
    part of the step is at most that times their share over the dataset's.
    The fine-tunes start from a network that has never seen a generated
    image, and there the generated rows' mean-loss gradient is about ten
    times the dataset rows', most of it in the downhill directions
    (bench/experiments/gradient_share.py; docs/experiments/generated-data-study.md). A
    cap no batch reaches is not the one-pass step: that weighs the height
    and slope terms by roof pixels rather than by rows.
    """
    parameters = [parameter for parameter in model.parameters() if parameter.requires_grad]
    parts, gradients = {}, []
    for source, rows in (("dataset", ~extra_rows), ("generated", extra_rows)):
        part = {key: value[rows] for key, value in batch.items()}
        losses = roof_losses(model(inputs[rows]), part)
        gradients.append(torch.autograd.grad(sum(losses.values()), parameters, allow_unused=True))
        parts[source] = (losses, float(rows.float().mean()))
    norms = [torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads if g is not None]))
             for grads in gradients]
    scale = min(1.0, cap * float(norms[0]) / max(float(norms[1]), 1e-12))
    (dataset_losses, dataset_share), (generated_losses, generated_share) = parts["dataset"], parts["generated"]
    for parameter, dataset, generated in zip(parameters, *gradients):
        terms = [g * weight for g, weight in ((dataset, dataset_share), (generated, generated_share * scale))
                 if g is not None]
        if terms:
            parameter.grad = sum(terms)
    return {key: dataset_share * dataset_losses[key] + generated_share * generated_losses[key]
            for key in dataset_losses}


def predict(model: RoofNet, images: torch.Tensor, masks: torch.Tensor | None, batch_size: int = 16) -> dict:
    """The network's outputs for letterboxed float images (B, 3, S, S) (masks or None), in batches, no grad."""
    rows = []
    with torch.no_grad():
        for start in range(0, len(images), batch_size):
            part = None if masks is None else masks[start:start + batch_size]
            rows.append(model(network_inputs(images[start:start + batch_size], part, model.config.resolution)))
    return {key: torch.cat([row[key] for row in rows]) for key in rows[0]}


def validation_point(model: RoofNet, val: dict, real_val: dict | None = None) -> dict:
    """Learning-curve figures on a fixed set of validation buildings (and with ``real_val``, load_real_set's
    held-out rows: their mask IoU and how many of their no-building crops are refused)."""
    images = val["image"].float() / 255.0
    automatic = predict(model, images, None)["mask"]
    found = automatic > 0
    truth = val["mask"]
    iou = mask_iou(found, truth)
    given = predict(model, images, val["mask"])
    roof = val["roof"]
    height_error = ((given["relative_height"] - val["relative"]).abs() * (RIDGE_HEIGHT - EAVE_HEIGHT))[roof]
    sloped = roof[:, 0] & (val["downhill"].norm(dim=1) > 0.5)
    cosine = (F.normalize(given["downhill"], dim=1) * val["downhill"]).sum(1)[sloped]
    figures = {"val_mask_iou": float(iou.mean()), "val_mask_iou_p10": float(torch.quantile(iou, 0.1)),
               "val_height_mae_px": float(height_error.mean()),
               "val_direction_accuracy": float((cosine > np.cos(np.radians(DIRECTION_TOLERANCE_DEGREES))).float().mean()),
               "val_buildings_refused": float(refused(automatic).float().mean())}
    if real_val is not None:
        real_logits = predict(model, real_val["image"].float() / 255.0, None)["mask"]
        positive, negative = real_val["positive"], real_val["negative"]
        real_iou = mask_iou(real_logits[positive] > 0, real_val["mask"][positive])
        figures.update({"real_mask_iou": float(real_iou.mean()), "real_mask_iou_p10": float(torch.quantile(real_iou, 0.1)),
                        "real_buildings_refused": float(refused(real_logits[positive]).float().mean()),
                        "real_negatives_refused": float(refused(real_logits[negative]).float().mean())})
    return figures


def mask_iou(found: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    return (found & truth).sum((1, 2, 3)).float() / (found | truth).sum((1, 2, 3)).clamp_min(1).float()


def refused(logits: torch.Tensor) -> torch.Tensor:
    """Per row (B, 1, S, S), whether engine.roof.reading finds no building at the centre of its mask logits."""
    def finds_none(probability: np.ndarray) -> bool:
        try:
            centre_component(probability)
        except EngineError:
            return True
        return False

    return torch.tensor([finds_none(p) for p in torch.sigmoid(logits[:, 0]).numpy()])


def train_roofnet(out, training: RoofNetTraining | Mapping | None = None, *, resume: bool = False,
                  device: str = "cpu", checkpoint_minutes: float = 5.0, progress=None,
                  stop_after: int | None = None) -> dict:
    """Train the roof network in ``out`` with the settings ``training``, or resume the run there (its own
    settings, which those named in ``training`` must match); returns the last log row. The generated data
    (``extra_data``) joins the train split of ``data``; validation stays on ``data``. ``progress(step,
    steps, row)`` follows it; ``stop_after`` ends early (tests)."""
    out = Path(out)
    device = resolve_device(device)
    state = read_state(out, resume)
    settings = run_settings(RoofNetTraining, out, state, training)
    start = None if state or settings.init is None else load_roofnet(settings.init)
    config = (RoofNetConfig.from_dict(state["config"]) if state else start.config if start
              else settings.network or RoofNetConfig())
    if start is not None and settings.network not in (None, start.config):
        raise EngineError(f"--resolution {settings.network.resolution}: --init {settings.init} is a network of "
                          f"resolution {start.config.resolution}; leave --resolution out to fine-tune it")
    train_set, base_count = load_training_set(settings.data, settings.extra_data)
    val = load_split(settings.data, "val", settings.validate_buildings) if settings.validate_buildings else None
    real, real_val = (load_real_set(settings.real_data, settings.validate_real, settings.seed,
                                    settings.real_user_crops)
                      if settings.real_data else (None, None))
    torch.manual_seed(settings.seed)
    model = RoofNet(config).to(device)
    if start is not None:
        model.load_state_dict(start.state_dict())
    train_set["height_weight"] = height_weights(train_set.pop("rise"), base_count, settings.extra_height_weight)

    def losses(step: int, generator: torch.Generator, network) -> dict:
        share = settings.extra_share if step < settings.extra_until * settings.steps else 0.0
        batch, extra_rows, given = draw_batch(train_set, generator, settings.batch_size, base_count, share,
                                              settings.mask_given, real, settings.real_share,
                                              settings.negative_share, settings.degrade)
        inputs = network_inputs(batch["image"], batch["mask"], config.resolution, given).to(device)
        batch = {key: value.to(device) for key, value in batch.items()}
        if settings.extra_gradient_cap is not None and extra_rows.any() and not extra_rows.all():
            return capped_step(network, inputs, batch, extra_rows.to(device), settings.extra_gradient_cap)
        terms = roof_losses(network(inputs), batch)
        sum(terms.values()).backward()
        return terms

    def log_row(step: int, terms: dict, lr: float, clock) -> dict:
        return {"step": step, "loss": sum(terms.values()).item(), **{key: value.item() for key, value in terms.items()},
                "lr": lr, "cpu_minutes": round(clock.cpu_seconds() / 60, 4)}

    def validate(ema) -> dict:
        figures = validation_point(ema.cpu(), val, real_val if settings.validate_real else None)
        ema.to(device)
        return figures

    trainer = Trainer(model, losses, log_row, lambda ema, extra: save_roofnet(out / MODEL_FILE, ema, extra),
                      validate=None if val is None else validate, model_config=config.to_dict())
    return train(settings, trainer, Session(out, device, checkpoint_minutes, progress, stop_after), state)
