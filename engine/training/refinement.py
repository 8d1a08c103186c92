"""Training the refinement (``python -m engine train``): its training set, objectives and losses, on the
loop that both trainers share (engine.training.loop).

Every random choice of a step (which buildings, which points, timesteps,
noise, augmentation) is drawn from a generator seeded by (seed, step), so a
run resumed from its checkpoint continues bit for bit where it stopped.
``torchrun --nproc_per_node K -m engine train ...`` trains with K processes
(gloo on the CPU, nccl on GPUs); each takes its share of every batch.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..core.camera import Letterbox
from ..core.frame import RIDGE_HEIGHT
from ..data.dataset import CombinedDatasets, PreparedDataset
from ..diffusion.samplers import Scheduler
from ..diffusion.schedules import NoiseSchedule, centre
from ..errors import EngineError
from ..heights.rule import Heights, model_z
from ..nets.checkpoints import save_checkpoint
from ..nets.denoiser import build_model
from ..nets.device import resolve_device
from ..roof.prior import BuildingPrior
from ..roof.truth import building_levels
from .loop import Session, Trainer, process_group, read_state, train
from .settings import RefinementTraining, run_settings

MODEL_FILE = "model.pt"
IMAGE_KEYS = ("image", "mask", "sobel", "prior_height")  # per-pixel inputs, in condition_maps' order


class TrainingSet:
    """Prepared buildings as training tensors, in the inference frame of their masks (cached in memory)."""

    def __init__(self, dataset: PreparedDataset, points: int, camera_model: str = "orthographic",
                 objective: str = "denoise", roofnet=None):
        self.dataset = dataset
        self.points = points
        self.camera_model = camera_model
        self.objective = objective
        self.cache: dict[int, dict] = {}
        self.trees: dict[int, cKDTree] = {}
        # With a roof network the start is the extrusion of the roof it reads, as in use; else the hip rule.
        self.roofs = roof_fields(roofnet, dataset) if roofnet is not None else None

    def __len__(self):
        return len(self.dataset)

    def building(self, index: int) -> dict:
        if index not in self.cache:
            item = self.dataset[index]
            mask = item["mask"].astype(bool)
            letterbox = Letterbox(width=int(item["letterbox"][0]), height=int(item["letterbox"][1]))
            roof = None if self.roofs is None else self.roofs[index].astype(np.float64)
            prior = BuildingPrior(mask, letterbox, roof=roof)
            truth = training_truth(item)
            self.cache[index] = {
                "image": torch.from_numpy(item["image"]).permute(2, 0, 1).contiguous(),
                "mask": torch.from_numpy(mask.astype(np.float32))[None],
                "sobel": torch.from_numpy(item["sobel"].astype(np.float32))[None],
                "prior_height": torch.from_numpy(prior.height_map())[None],
                "target": torch.from_numpy(prior.to_normalised(truth).astype(np.float32)),
                "camera": torch.tensor(prior.camera_for(self.camera_model), dtype=torch.float32),
                "scale": torch.tensor(prior.radius, dtype=torch.float32),
            }
            if self.objective != "denoise":
                self.cache[index]["source"] = torch.from_numpy(prior.normalised.astype(np.float32))
            if self.objective == "prior_projection":
                self.trees[index] = cKDTree(self.cache[index]["target"].numpy())
        return self.cache[index]

    def batch(self, indices, generator: torch.Generator, augment: bool) -> dict:
        rows = []
        for index in indices:
            item = self.building(int(index))
            row = dict(item)
            if self.objective == "prior_projection":
                choice = torch.randperm(len(item["source"]), generator=generator)[: self.points]
                row["source"] = item["source"][choice]
                _, nearest = self.trees[int(index)].query(row["source"].numpy())
                row["target"] = item["target"][torch.from_numpy(nearest)]
            else:
                choice = torch.randperm(len(item["target"]), generator=generator)[: self.points]
                row["target"] = item["target"][choice]
            if self.objective == "chamfer":
                row["source"] = item["source"][torch.randperm(len(item["source"]), generator=generator)[: self.points]]
            rows.append(dihedral(row, generator) if augment else row)
        batch = {key: torch.stack([row[key] for row in rows]) for key in rows[0]}
        batch["image"] = batch["image"].float() / 255.0
        return batch


def training_truth(item: dict) -> np.ndarray:
    """A prepared building's true points in source pixels, on the training data's levels (walls to
    EAVE_HEIGHT, roof to RIDGE_HEIGHT): the frame the start is built in and the refinement works in, which
    ``--gsd`` with heights maps back to metres. A generated building's own eave and top are mapped there."""
    truth = item["points"].astype(np.float64) * float(item["radius"]) + item["centroid"]
    if "roof_levels" in item:
        eave, top = building_levels(item)
        truth[:, 2] = model_z(truth[:, 2], Heights(eave=eave, ridge=top), RIDGE_HEIGHT)
    return truth


def roof_fields(roofnet, dataset: PreparedDataset, batch: int = 16) -> list[np.ndarray]:
    """The roof network's field (float16 (S, S)) of every building of a dataset, read with its label mask."""
    from ..roof.reading import read_roofs

    fields = []
    for first in range(0, len(dataset), batch):
        items = [dataset[i] for i in range(first, min(first + batch, len(dataset)))]
        readings = read_roofs(roofnet, [item["image"] for item in items], [item["mask"].astype(bool) for item in items])
        fields.extend(reading.relative.astype(np.float16) for reading in readings)
    return fields


def dihedral(row: dict, generator: torch.Generator) -> dict:
    """One of the 8 flips and quarter turns, applied to images, cloud and camera together.

    A horizontal image flip is x -> -x with tx -> -tx; a vertical one y -> -y
    with ty -> -ty; a transpose swaps the roles: x' = -y, y' = -x with
    tx' = -ty, ty' = -tx (engine/camera.py's projection). Heights are untouched.
    """
    transpose, flip_x, flip_y = (torch.rand(3, generator=generator) < 0.5).tolist()
    row = dict(row)
    vectors = {key: row[key].clone() for key in ("target", "source", "camera") if key in row}  # (..., 3)
    images = {key: row[key] for key in IMAGE_KEYS}
    if transpose:
        images = {key: value.transpose(1, 2) for key, value in images.items()}
        for value in vectors.values():
            value[..., [0, 1]] = -value[..., [1, 0]]
    if flip_x:
        images = {key: value.flip(2) for key, value in images.items()}
        for value in vectors.values():
            value[..., 0] = -value[..., 0]
    if flip_y:
        images = {key: value.flip(1) for key, value in images.items()}
        for value in vectors.values():
            value[..., 1] = -value[..., 1]
    row.update(images, **vectors)
    return row


def validation_curve_point(model, data, count: int, points: int = 2048, steps: int | None = None,
                           roofnet=None) -> dict:
    """Mean metrics of the model on the first ``count`` validation buildings, fixed seed (the learning curve)."""
    from ..pipeline import ReconstructionPipeline
    from .evaluate import evaluate_pipeline

    pipeline = ReconstructionPipeline(model, roofnet, device=next(model.parameters()).device)
    report = evaluate_pipeline(pipeline, PreparedDataset(data, split="val", limit=count), points=points,
                               steps=steps, seed=0, batch=count, progress=False,
                               roof="hip" if roofnet is None else "network")
    return {"val_" + name: report[name] for name in ("model", "start")}


def chamfer_loss(output: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Two-way Chamfer distance (squared, mean over the points of each side) of batches of clouds (B, N, 3)."""
    with torch.no_grad():
        distances = torch.cdist(output, target)
        to_target, to_output = distances.argmin(dim=2), distances.argmin(dim=1)
    nearest_target = target.gather(1, to_target[..., None].expand(-1, -1, 3))
    nearest_output = output.gather(1, to_output[..., None].expand(-1, -1, 3))
    return (output - nearest_target).pow(2).sum(-1).mean() + (target - nearest_output).pow(2).sum(-1).mean()


def diffusion_loss(model, scheduler: Scheduler, batch: dict, generator: torch.Generator, device) -> torch.Tensor:
    core = unwrapped(model)
    config = core.config
    if config.objective == "chamfer":
        return refinement_chamfer_loss(model, scheduler, batch, device)
    x0 = batch["target"].to(device)
    # Denoising starts from the truth itself; prior projection from the prior's points, moved with the truth.
    start = batch["source"].to(device) if config.objective == "prior_projection" else x0
    if config.centred:
        shift = x0.mean(dim=1, keepdim=True)
        x0, start = x0 - shift, start - shift
    high = config.start_t if config.start == "prior" else config.timesteps
    t = torch.randint(0, high, (len(x0),), generator=generator)
    noise = scheduler.noise_like(x0, generator)
    output = model_output(model, scheduler.add_noise(start, noise, t), t, batch, device)
    if config.prediction == "epsilon":
        return (output - noise).pow(2).mean()
    _, _, c_out = core.preconditioning(t.to(device))
    # EDM's weighting 1 / c_out^2: every noise level contributes alike, the smallest ones included.
    return ((output - x0) / c_out).pow(2).mean()


def refinement_chamfer_loss(model, scheduler: Scheduler, batch: dict, device) -> torch.Tensor:
    """The step the default samples (the clean start at t = 0), scored by its Chamfer distance to the truth."""
    start, truth = batch["source"].to(device), batch["target"].to(device)
    if unwrapped(model).config.centred:
        shift = start.mean(dim=1, keepdim=True)  # what sampling knows: the start's own centre
        start, truth = start - shift, truth - shift
    t = torch.zeros(len(start), dtype=torch.long)
    x_t = scheduler.add_noise(start, torch.zeros_like(start), t)
    return chamfer_loss(model_output(model, x_t, t, batch, device), truth)


def model_output(model, x_t: torch.Tensor, t: torch.Tensor, batch: dict, device) -> torch.Tensor:
    """The (possibly distributed) model's output for x_t at timesteps t with the batch's conditioning,
    centred for a CDPM."""
    maps = unwrapped(model).condition_maps(*(batch[key].to(device) for key in IMAGE_KEYS))
    output = model(x_t, t.to(device), maps, batch["camera"].to(device), batch["scale"].to(device))
    return centre(output) if unwrapped(model).config.centred else output


def unwrapped(model):
    """The network inside a DistributedDataParallel wrapper, or the model itself."""
    return model.module if hasattr(model, "module") else model


def train_refinement(out, training: RefinementTraining | Mapping | None = None, *, resume: bool = False,
                     device: str = "cpu", checkpoint_minutes: float = 5.0, progress=None,
                     stop_after: int | None = None) -> dict:
    """Train a refinement in ``out`` with the settings ``training``, or resume the run there (its own
    settings, which those named in ``training`` must match); returns the last log row. ``progress(step,
    steps, row)`` follows it; ``stop_after`` ends early (tests)."""
    out = Path(out)
    distributed, rank, world = process_group(device)
    device = resolve_device(device)
    state = read_state(out, resume)
    settings = run_settings(RefinementTraining, out, state, training)
    config = settings.model
    roofnet = None
    if settings.roofnet is not None:
        from ..nets.checkpoints import load_roofnet

        roofnet = load_roofnet(settings.roofnet)
    buildings = CombinedDatasets([PreparedDataset(settings.data, split="train")]
                                 + [PreparedDataset(extra, split=None) for extra in settings.extra_data])
    dataset = TrainingSet(buildings, config.train_points, config.camera, config.objective, roofnet)
    if len(dataset) == 0:
        raise EngineError(f"no training buildings in {settings.data}: prepare the dataset first "
                          "(python -m engine prepare)")
    torch.manual_seed(settings.seed)
    model = build_model(config)
    if settings.init is not None and state is None:
        from ..nets.checkpoints import read_checkpoint

        model.load_state_dict(read_checkpoint(settings.init)["model"])  # fine-tune: same network, maybe another objective
    scheduler = Scheduler(NoiseSchedule(config.timesteps, config.beta_start, config.beta_end),
                          config.centred, config.prediction)

    def losses(step: int, generator: torch.Generator, network) -> dict:
        indices = torch.randint(0, len(dataset), (settings.batch_size,), generator=generator)
        batch = dataset.batch(indices[rank::world], generator, settings.augment)
        loss = diffusion_loss(network, scheduler, batch, generator, device)
        loss.backward()
        return {"loss": loss}

    def log_row(step: int, losses: dict, lr: float, clock) -> dict:
        return {"step": step, "loss": losses["loss"].item(), "lr": lr, "seconds": round(clock.seconds(), 2)}

    trainer = Trainer(model, losses, log_row, lambda ema, extra: save_checkpoint(out / MODEL_FILE, ema, config, extra),
                      validate=lambda ema: validation_curve_point(ema, settings.data, settings.validate_buildings,
                                                                  roofnet=roofnet),
                      model_config=config.to_dict())
    session = Session(out, device, checkpoint_minutes, progress, stop_after, distributed, rank)
    return train(settings, trainer, session, state)

