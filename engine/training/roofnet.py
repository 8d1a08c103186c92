"""Training the roof network on a prepared dataset (``python -m engine train-roof``).

Dense targets per letterboxed pixel, from the prepared layout's version-2
rasters: the building mask (BCE + Dice), the relative roof height
(h - eave) / (ridge - eave) and the downhill direction (L1 each, on the roof).
The eave and ridge are the RoofGraphDataset's construction constants
(engine.prior), so the relative height is what is left of the roof's shape.
Every random choice of a step is drawn from a generator seeded by
(seed, step): a resumed run continues where it stopped. The learning curve
(validation mask IoU without a mask, roof height error and direction accuracy
with the label mask, on a fixed set of validation buildings) is logged
against CPU minutes every few minutes.
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from ..data.dataset import PreparedDataset
from ..errors import EngineError
from ..core.imaging import STRETCH_PERCENTILES
from ..core.files import atomic_path
from ..nets.device import resolve_device
from ..core.frame import EAVE_HEIGHT, RIDGE_HEIGHT
from .loss_choices import HEIGHT_LOSSES, HEIGHT_WEIGHTS, SQUARED_HEIGHT_MATCH
from .refinement import append_json_line, checkpointed_steps, learning_rate
from ..roof.truth import building_levels, relative_roof
from ..nets.roofnet import RoofNet, RoofNetConfig, network_inputs
from ..nets.checkpoints import load_roofnet, save_roofnet

STATE_FILE = "state.pt"
MODEL_FILE = "roofnet.pt"
METRICS_FILE = "metrics.jsonl"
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
    engine.imaging.to_rgb8 stretches so.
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


# How a run mixes in generated data and weighs its losses, with the defaults an older state lacks: saved in
# the state (so --resume keeps them) and in the roof network's metadata.
MIXING_DEFAULTS = {"extra_share": None, "extra_until": 1.0, "height_loss": "l1", "extra_height_loss": None,
                   "squared_match": SQUARED_HEIGHT_MATCH, "extra_height_weight": "even", "extra_mask_given": None,
                   "extra_gradient_cap": None}


def masks_given(generator: torch.Generator, extra_rows: torch.Tensor, mask_given: float,
                extra_mask_given: float | None) -> torch.Tensor:
    """Which rows of a batch see their mask as an input: each with probability ``mask_given``, a generated
    row (``extra_rows``) with ``extra_mask_given`` (None: the same)."""
    share = mask_given if extra_mask_given is None else extra_mask_given
    return torch.rand(len(extra_rows), generator=generator) < torch.where(extra_rows, share, mask_given)


def draw_batch(train: dict, generator: torch.Generator, batch_size: int, base_count: int, extra_share: float | None,
               mask_given: float, extra_mask_given: float | None) -> tuple[dict, torch.Tensor, torch.Tensor]:
    """One training batch as train-roof draws it: its augmented rows, which of them are generated, and which
    see their mask as an input."""
    indices = draw_indices(generator, batch_size, base_count, len(train["image"]), extra_share)
    batch = augment({key: value[indices] for key, value in train.items()}, generator)
    extra_rows = indices >= base_count
    return batch, extra_rows, masks_given(generator, extra_rows, mask_given, extra_mask_given)


def height_weights(rise: torch.Tensor, base_count: int, extra_height_weight: str) -> torch.Tensor:
    """Each training row's weight in the relative-height loss.

    "even": 1 everywhere. "rise": on the rows after ``base_count`` (the
    generated ones) the roof's rise over its mean there, so they keep their
    total weight but share it as the geometry does: the relative height is in
    units of the rise, so one error costs a generated shed (a rise of metres)
    about seven times what it costs a flat roof (a parapet), in CD and in
    metres alike (README, "Does the generated data teach?"). "capped-rise":
    the same weights capped at 1, so that only roofs of little rise (flat
    ones) count less and no generated roof counts more than a dataset row.
    """
    weights = torch.ones(len(rise))
    if extra_height_weight in ("rise", "capped-rise") and len(rise) > base_count:
        extra = rise[base_count:]
        weights[base_count:] = extra / extra.mean().clamp_min(1e-6)
        if extra_height_weight == "capped-rise":
            weights = weights.clamp_max(1.0)
    return weights


def roof_losses(outputs: dict, batch: dict, height_loss: str = "l1", extra_height_loss: str | None = None,
                from_extra: torch.Tensor | None = None, squared_match: float = SQUARED_HEIGHT_MATCH) -> dict:
    """Mask (BCE + Dice), relative height and downhill losses on the roof.

    ``height_loss`` "squared" seeks the mean where L1 seeks the median: where
    the image cannot tell two roofs apart (a shed from a flat roof seen from
    above) the median is one of them, the mean lies between.
    ``extra_height_loss`` (None: ``height_loss``) is used instead on the rows
    that ``from_extra`` (B,) marks, so that each source gets its own.
    ``squared_match``: the error at which the squared loss's slope equals
    L1's (below it, its pull is the weaker). ``batch["height_weight"]`` (B,),
    where present, weighs each row's height error (height_weights).
    """
    mask = batch["mask"].float()
    logits = outputs["mask"]
    probability = torch.sigmoid(logits)
    dice = 1 - (2 * (probability * mask).sum((1, 2, 3)) + 1) / (probability.sum((1, 2, 3)) + mask.sum((1, 2, 3)) + 1)
    roof = batch["roof"].float()
    area = roof.sum().clamp_min(1.0)
    error = outputs["relative_height"] - batch["relative"]
    height = height_error(error, height_loss, squared_match)
    if extra_height_loss not in (None, height_loss) and from_extra is not None:
        height = torch.where(from_extra.view(-1, 1, 1, 1), height_error(error, extra_height_loss, squared_match),
                             height)
    if "height_weight" in batch:
        height = height * batch["height_weight"].view(-1, 1, 1, 1)
    return {
        "mask": F.binary_cross_entropy_with_logits(logits, mask) + dice.mean(),
        "height": (height * roof).sum() / area,
        "downhill": ((outputs["downhill"] - batch["downhill"]).abs().sum(1, keepdim=True) * roof).sum() / area,
    }


def capped_step(model: RoofNet, inputs: torch.Tensor, batch: dict, extra_rows: torch.Tensor, mixing: dict) -> dict:
    """Leave in the parameters' .grad a batch's gradient with its generated rows' part capped; returns the losses.

    The dataset's rows and the generated rows (``extra_rows``) are passed
    apart, each with its own mean loss (roof_losses on its rows alone), and
    their gradients summed by their shares of the rows. Before that, the
    generated rows' gradient is scaled down to at most
    ``mixing["extra_gradient_cap"]`` times the dataset rows' norm, so their
    part of the step is at most that times their share over the dataset's.
    The fine-tunes start from a network that has never seen a generated
    image, and there the generated rows' mean-loss gradient is about ten
    times the dataset rows', most of it in the downhill directions
    (bench/gradient_share.py; README, "Does the generated data teach?"). A
    cap no batch reaches is not the one-pass step: that weighs the height
    and slope terms by roof pixels rather than by rows.
    """
    parameters = [parameter for parameter in model.parameters() if parameter.requires_grad]
    parts, gradients = {}, []
    for source, rows in (("dataset", ~extra_rows), ("generated", extra_rows)):
        part = {key: value[rows] for key, value in batch.items()}
        losses = roof_losses(model(inputs[rows]), part, mixing["height_loss"], mixing["extra_height_loss"],
                             torch.full((int(rows.sum()),), source == "generated", device=inputs.device),
                             mixing["squared_match"])
        gradients.append(torch.autograd.grad(sum(losses.values()), parameters, allow_unused=True))
        parts[source] = (losses, float(rows.float().mean()))
    norms = [torch.linalg.vector_norm(torch.stack([torch.linalg.vector_norm(g) for g in grads if g is not None]))
             for grads in gradients]
    scale = min(1.0, mixing["extra_gradient_cap"] * float(norms[0]) / max(float(norms[1]), 1e-12))
    (dataset_losses, dataset_share), (generated_losses, generated_share) = parts["dataset"], parts["generated"]
    for parameter, dataset, generated in zip(parameters, *gradients):
        terms = [g * weight for g, weight in ((dataset, dataset_share), (generated, generated_share * scale))
                 if g is not None]
        if terms:
            parameter.grad = sum(terms)
    return {key: dataset_share * dataset_losses[key] + generated_share * generated_losses[key]
            for key in dataset_losses}


def height_error(error: torch.Tensor, height_loss: str, squared_match: float = SQUARED_HEIGHT_MATCH) -> torch.Tensor:
    if height_loss == "squared":
        return error.square() / (2 * squared_match)
    return error.abs()


def predict(model: RoofNet, images: torch.Tensor, masks: torch.Tensor | None, batch_size: int = 16) -> dict:
    """The network's outputs for letterboxed float images (B, 3, S, S) (masks or None), in batches, no grad."""
    rows = []
    with torch.no_grad():
        for start in range(0, len(images), batch_size):
            part = None if masks is None else masks[start:start + batch_size]
            rows.append(model(network_inputs(images[start:start + batch_size], part, model.config.resolution)))
    return {key: torch.cat([row[key] for row in rows]) for key in rows[0]}


def validation_point(model: RoofNet, val: dict) -> dict:
    """Learning-curve figures on a fixed set of validation buildings."""
    images = val["image"].float() / 255.0
    found = predict(model, images, None)["mask"] > 0
    truth = val["mask"]
    iou = ((found & truth).sum((1, 2, 3)).float() / (found | truth).sum((1, 2, 3)).clamp_min(1).float())
    given = predict(model, images, val["mask"])
    roof = val["roof"]
    height_error = ((given["relative_height"] - val["relative"]).abs() * (RIDGE_HEIGHT - EAVE_HEIGHT))[roof]
    sloped = roof[:, 0] & (val["downhill"].norm(dim=1) > 0.5)
    cosine = (F.normalize(given["downhill"], dim=1) * val["downhill"]).sum(1)[sloped]
    return {"val_mask_iou": float(iou.mean()), "val_mask_iou_p10": float(torch.quantile(iou, 0.1)),
            "val_height_mae_px": float(height_error.mean()),
            "val_direction_accuracy": float((cosine > np.cos(np.radians(DIRECTION_TOLERANCE_DEGREES))).float().mean())}


def train_roofnet(data, out, steps: int = 3600, batch_size: int = 16, lr: float = 2e-3, warmup: int = 100,
                  ema_decay: float = 0.998, mask_given: float = 0.5, seed: int = 0, device: str = "cpu",
                  resume: bool = False, checkpoint_minutes: float = 5.0, validate_minutes: float = 5.0,
                  validate_buildings: int = 48, config: RoofNetConfig | None = None, progress: bool = True,
                  stop_after: int | None = None, extra_data=(), init=None, extra_share: float | None = None,
                  extra_until: float = 1.0, height_loss: str = "l1", extra_height_loss: str | None = None,
                  squared_match: float = SQUARED_HEIGHT_MATCH, extra_height_weight: str = "even",
                  extra_mask_given: float | None = None, extra_gradient_cap: float | None = None) -> dict:
    """Train (or resume) the roof network in ``out``; returns the last logged figures.

    ``extra_data``: more prepared folders whose every building joins the train
    split of ``data`` (generated sets); validation stays on ``data``.
    ``extra_share``: the fraction of each batch drawn from them (None: as many
    as their share of the buildings). ``extra_until``: the fraction of the
    steps after which batches come from ``data`` alone, so that the run ends
    on the distribution it is validated on. ``init``: a roof-network
    checkpoint to start from (fine-tuning) instead of random weights.
    ``height_loss``: "l1" or "squared" (roof_losses); ``extra_height_loss``
    the same for the rows of ``extra_data`` (None: ``height_loss``);
    ``squared_match`` the squared loss's scale (roof_losses);
    ``extra_height_weight`` one of HEIGHT_WEIGHTS (height_weights).
    ``mask_given``: the fraction of rows whose mask is an input (the rest
    learn it from the image too); ``extra_mask_given`` the same for the rows of
    ``extra_data`` (None: ``mask_given``). ``extra_gradient_cap``: None, or
    the most a generated row may pull against a dataset row (capped_step).
    """
    for option, value in (("--height-loss", height_loss), ("--extra-height-loss", extra_height_loss)):
        if value is not None and value not in HEIGHT_LOSSES:
            raise EngineError(f"{option} {value!r} is unknown: choose one of {', '.join(HEIGHT_LOSSES)}")
    if extra_height_weight not in HEIGHT_WEIGHTS:
        raise EngineError(f"--extra-height-weight {extra_height_weight!r} is unknown: choose one of "
                          f"{', '.join(HEIGHT_WEIGHTS)}")
    if not 0.0 < squared_match <= 1.0:
        raise EngineError(f"--squared-match {squared_match} is not an error in relative height: give a value "
                          "above 0 and at most 1")
    for option, value in (("--extra-share", extra_share), ("--extra-mask-given", extra_mask_given)):
        if value is not None and not 0.0 <= value <= 1.0:
            raise EngineError(f"{option} {value} is not a fraction: give a value from 0 to 1")
    if extra_gradient_cap is not None and not extra_gradient_cap > 0.0:
        raise EngineError(f"--extra-gradient-cap {extra_gradient_cap} is not a ratio of gradient norms: give a value "
                          "above 0")
    if not 0.0 <= extra_until <= 1.0:
        raise EngineError(f"--extra-until {extra_until} is not a fraction of the steps: give a value from 0 to 1")
    mixing_options = [option for option, given in (("--extra-share", extra_share is not None),
                                                   ("--extra-until", extra_until != 1.0),
                                                   ("--extra-height-loss", extra_height_loss is not None),
                                                   ("--extra-height-weight", extra_height_weight != "even"),
                                                   ("--extra-mask-given", extra_mask_given is not None),
                                                   ("--extra-gradient-cap", extra_gradient_cap is not None))
                      if given]
    if mixing_options and not extra_data:
        raise EngineError(f"{' and '.join(mixing_options)}: these mix in generated data, but no --extra-data was given: "
                          "add --extra-data GENERATED_PREPARED or drop them")
    out = Path(out)
    device = resolve_device(device)
    state_path = out / STATE_FILE
    if resume and not state_path.exists():
        raise EngineError(f"--resume given but {state_path} does not exist: start without --resume")
    if not resume and state_path.exists():
        raise EngineError(f"{out} already holds a run: pass --resume to continue it or choose another --out")
    state = torch.load(state_path, map_location="cpu", weights_only=True) if resume else None
    data_folder = str(Path(data).resolve())
    extra_folders = [str(Path(extra).resolve()) for extra in extra_data]
    # Older states lack the keys; a resume on other data would go on silently with what it was given.
    if state is not None and state.get("data", data_folder) != data_folder:
        raise EngineError(f"--resume: {out} was trained with --data {state['data']}, not {data_folder}: "
                          "give its --data to continue it")
    if state is not None and state.get("extra_data", extra_folders) != extra_folders:
        raise EngineError(f"--resume: {out} was trained with --extra-data {' '.join(state['extra_data']) or '(none)'}"
                          f", not {' '.join(extra_folders) or '(none)'}: give its --extra-data to continue it")
    start = None if state or init is None else load_roofnet(init)
    config = RoofNetConfig.from_dict(state["config"]) if state else start.config if start else (config or RoofNetConfig())
    train, base_count = load_training_set(data, extra_data)
    val = load_split(data, "val", validate_buildings) if validate_buildings else None
    torch.manual_seed(seed)
    model = RoofNet(config).to(device)
    if start is not None:
        model.load_state_dict(start.state_dict())
    ema = copy.deepcopy(model).eval()
    optimiser = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    step, cpu_before = 0, 0.0
    if state:
        model.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
        optimiser.load_state_dict(state["optimiser"])
        step, steps, batch_size, lr, seed = state["step"], state["steps"], state["batch_size"], state["lr"], state["seed"]
        cpu_before = state["cpu_seconds"]
    mixing = {key: state.get(key, default) for key, default in MIXING_DEFAULTS.items()} if state else {
        "extra_share": extra_share, "extra_until": extra_until, "height_loss": height_loss,
        "extra_height_loss": extra_height_loss, "squared_match": squared_match,
        "extra_height_weight": extra_height_weight, "extra_mask_given": extra_mask_given,
        "extra_gradient_cap": extra_gradient_cap}
    train["height_weight"] = height_weights(train.pop("rise"), base_count, mixing["extra_height_weight"])
    cpu_started = time.process_time()

    def cpu_seconds():
        return cpu_before + time.process_time() - cpu_started

    def save_state():
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(state_path) as temporary:
            torch.save({"config": config.to_dict(), "model": model.state_dict(), "ema": ema.state_dict(),
                        "optimiser": optimiser.state_dict(), "step": step, "steps": steps,
                        "batch_size": batch_size, "lr": lr, "seed": seed, "cpu_seconds": cpu_seconds(),
                        "data": data_folder, "extra_data": extra_folders, **mixing}, temporary)
        save_roofnet(out / MODEL_FILE, ema, {"step": step, "data": str(data), "cpu_seconds": cpu_seconds(),
                                             "extra_data": [str(extra) for extra in extra_data], **mixing,
                                             "init": None if init is None else str(init)})

    last_validation = time.monotonic()
    logged: dict = {}
    bar = tqdm(total=steps, initial=step, disable=not progress, desc="train roof network")
    with checkpointed_steps(save_state, checkpoint_minutes, stop_after, bar) as (interrupted, step_done):
        while step < steps and not interrupted.is_set():
            generator = torch.Generator().manual_seed(seed * 1_000_003 + step)
            share = mixing["extra_share"] if step < mixing["extra_until"] * steps else 0.0
            batch, extra_rows, given = draw_batch(train, generator, batch_size, base_count, share, mask_given,
                                                  mixing["extra_mask_given"])
            inputs = network_inputs(batch["image"], batch["mask"], config.resolution, given)
            for group in optimiser.param_groups:
                group["lr"] = learning_rate(step, steps, lr, warmup)
            batch = {key: value.to(device) for key, value in batch.items()}
            optimiser.zero_grad(set_to_none=True)
            if mixing["extra_gradient_cap"] is not None and extra_rows.any() and not extra_rows.all():
                losses = capped_step(model, inputs.to(device), batch, extra_rows.to(device), mixing)
            else:
                losses = roof_losses(model(inputs.to(device)), batch, mixing["height_loss"],
                                     mixing["extra_height_loss"], extra_rows.to(device), mixing["squared_match"])
                sum(losses.values()).backward()
            loss = sum(losses.values())
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            optimiser.step()
            with torch.no_grad():
                decay = min(ema_decay, (1 + step) / (10 + step))
                for averaged, current in zip(ema.parameters(), model.parameters()):
                    averaged.lerp_(current, 1 - decay)
            step += 1
            bar.update(1)
            logged = {"step": step, "loss": loss.item(), **{k: v.item() for k, v in losses.items()},
                      "lr": optimiser.param_groups[0]["lr"], "cpu_minutes": round(cpu_seconds() / 60, 4)}
            if step % 50 == 0:
                append_json_line(out / METRICS_FILE, logged)
            if val is not None and (time.monotonic() - last_validation > validate_minutes * 60 or step == steps):
                ema.eval()
                append_json_line(out / METRICS_FILE, {"step": step, "cpu_minutes": round(cpu_seconds() / 60, 4),
                                                      **validation_point(ema.cpu(), val)})
                ema.to(device)
                last_validation = time.monotonic()
            if step_done(step):
                break
    return logged
