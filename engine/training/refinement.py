"""Training: AdamW with warm-up and cosine decay, EMA weights, gradient clipping, atomic checkpoints.

Every random choice of a step (which buildings, which points, timesteps,
noise, augmentation) is drawn from a generator seeded by (seed, step), so a
run resumed from its checkpoint continues bit for bit where it stopped.
``torchrun --nproc_per_node K -m engine train ...`` trains with K processes
(gloo on the CPU, nccl on GPUs); each takes its share of every batch.
"""
from __future__ import annotations

import copy
import json
import math
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from scipy.spatial import cKDTree
from tqdm import tqdm

from ..core.camera import Letterbox
from ..nets.config import CONFIGS, ModelConfig, OBJECTIVES, get_config
from ..data.dataset import CombinedDatasets, PreparedDataset
from ..diffusion.samplers import Scheduler
from ..diffusion.schedules import NoiseSchedule, centre
from ..errors import EngineError
from ..core.files import atomic_path
from ..nets.checkpoints import save_checkpoint
from ..nets.denoiser import build_model
from ..nets.device import resolve_device
from ..geo.heights import Heights, model_z
from ..core.frame import RIDGE_HEIGHT
from ..roof.prior import BuildingPrior
from ..roof.truth import building_levels

STATE_FILE = "state.pt"
MODEL_FILE = "model.pt"
METRICS_FILE = "metrics.jsonl"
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


def learning_rate(step: int, total: int, peak: float, warmup: int) -> float:
    if step < warmup:
        return peak * (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return peak * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * progress)))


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


def run_training(data, config_name: str, out, steps: int = 20000, batch_size: int = 8, lr: float = 2e-3,
                 warmup: int = 200, ema_decay: float = 0.999, clip: float = 1.0, seed: int = 0,
                 device: str = "cpu", resume: bool = False, checkpoint_minutes: float = 5.0,
                 augment: bool = True, overrides: dict | None = None, progress: bool = True,
                 stop_after: int | None = None, validate_minutes: float = 10.0, validate_buildings: int = 8,
                 encoder_weights=None, init=None, roofnet_path=None, extra_data=()) -> dict:
    """Train (or resume) a run in ``out``; returns the last logged metrics. ``stop_after`` ends early (tests)."""
    out = Path(out)
    distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
    if distributed and not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    rank, world = (dist.get_rank(), dist.get_world_size()) if distributed else (0, 1)
    device = resolve_device(device)
    if device.type == "cuda" and distributed:
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    state_path = out / STATE_FILE
    if resume and state_path.exists():
        state = torch.load(state_path, map_location="cpu", weights_only=True)
        config = ModelConfig.from_dict(state["config"])
        roofnet_path = state.get("roofnet") or roofnet_path
        extra_data = state.get("extra_data", extra_data)
    elif resume:
        raise EngineError(f"--resume given but {state_path} does not exist: start without --resume")
    elif state_path.exists():
        raise EngineError(f"{out} already holds a run: pass --resume to continue it or choose another --out")
    else:
        state = None
        config = get_config(config_name, **(overrides or {}))

    roofnet = None
    if roofnet_path is not None:
        from ..nets.checkpoints import load_roofnet

        roofnet = load_roofnet(roofnet_path)
    buildings = CombinedDatasets([PreparedDataset(data, split="train")]
                                 + [PreparedDataset(extra, split=None) for extra in extra_data])
    dataset = TrainingSet(buildings, config.train_points, config.camera, config.objective, roofnet)
    if len(dataset) == 0:
        raise EngineError(f"no training buildings in {data}: prepare the dataset first (python -m engine prepare)")
    torch.manual_seed(seed)
    model = build_model(config)
    if init is not None and state is None:
        from ..nets.checkpoints import read_checkpoint

        model.load_state_dict(read_checkpoint(init)["model"])  # fine-tune: same network, maybe another objective
    if encoder_weights is not None and state is None:
        if model.encoder is None:
            raise EngineError(f"configuration {config.name} has no image encoder to load weights into")
        model.encoder.load_local_weights(encoder_weights)
    model = model.to(device)
    ema = copy.deepcopy(model).eval()
    optimiser = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    step = 0
    if state is not None:
        model.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
        optimiser.load_state_dict(state["optimiser"])
        step = state["step"]
        steps, batch_size, lr, seed = state["steps"], state["batch_size"], state["lr"], state["seed"]
    trained = torch.nn.parallel.DistributedDataParallel(model) if distributed else model
    scheduler = Scheduler(NoiseSchedule(config.timesteps, config.beta_start, config.beta_end),
                          config.centred, config.prediction)

    def save_state():
        if rank != 0:
            return
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(state_path) as temporary:
            torch.save({"config": config.to_dict(), "model": model.state_dict(), "ema": ema.state_dict(),
                        "optimiser": optimiser.state_dict(), "step": step, "steps": steps,
                        "batch_size": batch_size, "lr": lr, "seed": seed,
                        "roofnet": None if roofnet_path is None else str(roofnet_path),
                        "extra_data": [str(extra) for extra in extra_data]}, temporary)
        save_checkpoint(out / MODEL_FILE, ema, config, {"step": step, "data": str(data)})

    last_validation = time.monotonic()
    started = time.monotonic()
    logged: dict = {}
    bar = tqdm(total=steps, initial=step, disable=not progress or rank != 0, desc=f"train {config.name}")
    with checkpointed_steps(save_state, checkpoint_minutes, stop_after, bar) as (interrupted, step_done):
        while step < steps and not agreed_stop(interrupted, distributed, device):
            generator = torch.Generator().manual_seed(seed * 1_000_003 + step)
            indices = torch.randint(0, len(dataset), (batch_size,), generator=generator)
            batch = dataset.batch(indices[rank::world], generator, augment)
            for group in optimiser.param_groups:
                group["lr"] = learning_rate(step, steps, lr, warmup)
            loss = diffusion_loss(trained, scheduler, batch, generator, device)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
            optimiser.step()
            with torch.no_grad():
                decay = min(ema_decay, (1 + step) / (10 + step))  # warm-up: early averages forget the init
                for averaged, current in zip(ema.parameters(), model.parameters()):
                    averaged.lerp_(current, 1 - decay)
                for averaged, current in zip(ema.buffers(), model.buffers()):
                    averaged.copy_(current)
            step += 1
            elapsed = time.monotonic() - started
            logged = {"step": step, "loss": loss.item(), "lr": optimiser.param_groups[0]["lr"],
                      "seconds": round(elapsed, 2)}
            bar.update(1)
            bar.set_postfix(loss=f"{logged['loss']:.4f}", it_s=f"{bar.format_dict.get('rate') or 0:.2f}")
            if rank == 0 and (step % 50 == 0 or step == steps):
                append_json_line(out / METRICS_FILE, logged)
            if rank == 0 and validate_buildings and time.monotonic() - last_validation > validate_minutes * 60:
                append_json_line(out / METRICS_FILE, {"step": step, "seconds": round(elapsed, 2),
                                                      **validation_curve_point(ema, data, validate_buildings,
                                                                               roofnet=roofnet)})
                last_validation = time.monotonic()
            if step_done(step):
                break
    return logged


def agreed_stop(interrupted: threading.Event, distributed: bool, device) -> bool:
    """Whether to stop before the next step. Under torchrun every process stops after the same step: a signal
    may reach one worker only, or the workers during different steps, and one that stopped alone would leave
    the others in their next all-reduce (they fail there, losing what the first process had not saved)."""
    if not distributed:
        return interrupted.is_set()
    flag = torch.tensor([float(interrupted.is_set())], device=device)
    dist.all_reduce(flag, op=dist.ReduceOp.MAX)
    return bool(flag.item())


def catch_stop_signals():
    """An Event that Ctrl-C or SIGTERM sets instead of killing a training (so it saves and stops), and the
    function that puts the previous handlers back. Handlers can only be installed from the main thread
    (a library caller may train on another); elsewhere the Event is never set by a signal."""
    stop = threading.Event()
    if threading.current_thread() is not threading.main_thread():
        return stop, lambda: None
    previous = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}

    def restore() -> None:
        for sig, handler in previous.items():
            signal.signal(sig, handler)

    return stop, restore


@contextmanager
def checkpointed_steps(save_state, checkpoint_minutes: float, stop_after: int | None, bar):
    """Saving and stopping around a training loop (this one's and the roof network's). Within it, Ctrl-C or
    SIGTERM sets the yielded Event (catch_stop_signals), and the yielded ``step_done(step)``, called after
    each step, saves the run when ``checkpoint_minutes`` have passed since the last save and says whether
    ``stop_after`` steps are done. Leaving it without an error saves the run once more; either way the
    progress ``bar`` closes and the signal handlers are put back."""
    interrupted, restore_signals = catch_stop_signals()
    last_save = time.monotonic()

    def step_done(step: int) -> bool:
        nonlocal last_save
        if time.monotonic() - last_save > checkpoint_minutes * 60:
            save_state()
            last_save = time.monotonic()
        return stop_after is not None and step >= stop_after

    try:
        yield interrupted, step_done
        save_state()
    finally:
        bar.close()
        restore_signals()


def append_json_line(path: Path, row: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        handle.write(json.dumps(row) + "\n")


def report_training_end(state_path: Path, model_path: Path, what: str) -> int:
    """A training command's last word and exit status: 0 and "WHAT written to ..." for a finished run; 130 and
    how to resume for one that Ctrl-C or SIGTERM stopped, saved but unfinished (scripts take the written line
    to mean finished, and skip the run)."""
    state = torch.load(state_path, map_location="cpu", weights_only=True)
    if state["step"] < state["steps"]:
        print(f"stopped at step {state['step']} of {state['steps']}: the run is saved in {state_path.parent}; give "
              "the same command with --resume to continue it", file=sys.stderr)
        return 130
    print(f"{what} written to {model_path}")
    return 0
