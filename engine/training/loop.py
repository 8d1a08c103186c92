"""The loop under both trainers: AdamW with warm-up and cosine decay, EMA weights, gradient clipping, atomic
checkpoints every few minutes, a stop on Ctrl-C or SIGTERM that saves, resume, and the learning-curve log.

A run's settings are one dataclass (``settings.Training`` and its kinds), stored whole in the run's state: a
resume rebuilds them from there (``settings.run_settings``). Every random
choice of a step is drawn from a generator seeded by (seed, step), so a resumed run continues bit for bit.
Under ``torchrun`` (``distributed``) each process takes its share of every batch and the first one saves.
"""
from __future__ import annotations

import copy
import json
import math
import os
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import torch
import torch.distributed as dist

from ..core.files import atomic_path
from ..errors import EngineError
from ..settings import torchrun_environment
from .settings import Training

STATE_FILE = "state.pt"
METRICS_FILE = "metrics.jsonl"
LOG_EVERY = 50  # steps between the loss lines of the metrics log
def read_state(out: Path, resume: bool) -> dict | None:
    """The saved state of the run in ``out`` for a resume, None for a new run; one line where they disagree."""
    state_path = out / STATE_FILE
    if resume and not state_path.exists():
        raise EngineError(f"--resume given but {state_path} does not exist: start without --resume")
    if not resume and state_path.exists():
        raise EngineError(f"{out} already holds a run: pass --resume to continue it or choose another --out")
    if not resume:
        return None
    state = torch.load(state_path, map_location="cpu", weights_only=True)
    if "training" not in state:
        raise EngineError(f"{state_path} was saved before the training settings were stored whole: finish it with "
                          "the version that started it, or start the run again")
    return state


def run_state(out: Path) -> tuple[int, int]:
    """How far the run in ``out`` got: (step, steps)."""
    state = torch.load(out / STATE_FILE, map_location="cpu", weights_only=True)
    return state["step"], state["training"]["steps"]


def process_group(device_name: str) -> tuple[bool, int, int]:
    """(distributed, rank, world) of this process: under torchrun the process group joined (gloo on the CPU,
    nccl on GPUs), else (False, 0, 1)."""
    if torchrun_environment()[1] <= 1:
        return False, 0, 1
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device_name == "cuda" else "gloo")
    if device_name == "cuda":
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    return True, dist.get_rank(), dist.get_world_size()


@dataclass
class Session:
    """How this process runs a training, apart from its settings: nothing here changes what it learns."""
    out: Path
    device: torch.device
    checkpoint_minutes: float = 5.0
    progress: Callable[[int, int, dict], None] | None = None  # (step, steps, the step's log row), first process
    stop_after: int | None = None  # end early after this step (tests)
    distributed: bool = False
    rank: int = 0

    def __post_init__(self):
        if not (math.isfinite(self.checkpoint_minutes) and self.checkpoint_minutes >= 0):  # 0: after every step
            raise EngineError(f"--checkpoint-minutes must be a finite number of minutes, at least 0, not "
                              f"{self.checkpoint_minutes}")


@dataclass
class Trainer:
    """What one kind of training hands the loop. ``losses(step, generator, network)`` computes a step's
    losses on ``network`` (the model, or its distributed wrapper) and leaves their gradients in the model;
    ``log_row(step, losses, lr, clock)`` is the step's metrics line; ``validate(ema)`` the learning curve's
    figures; ``save_model(ema, extra)`` writes the EMA weights where ``reconstruct`` reads them."""
    model: torch.nn.Module
    losses: Callable[[int, torch.Generator, torch.nn.Module], dict]
    log_row: Callable[[int, dict, float, "Clock"], dict]
    save_model: Callable[[torch.nn.Module, dict], None]
    validate: Callable[[torch.nn.Module], dict] | None = None
    model_config: dict = field(default_factory=dict)


class Clock:
    """Wall seconds since this session started, and CPU seconds over the whole run (resumes included)."""

    def __init__(self, cpu_before: float = 0.0):
        self.started, self.cpu_started, self.cpu_before = time.monotonic(), time.process_time(), cpu_before

    def seconds(self) -> float:
        return time.monotonic() - self.started

    def cpu_seconds(self) -> float:
        return self.cpu_before + time.process_time() - self.cpu_started


def learning_rate(step: int, total: int, peak: float, warmup: int) -> float:
    """Linear warm-up over ``warmup`` steps, then a cosine decay to a tenth of ``peak``."""
    if step < warmup:
        return peak * (step + 1) / warmup
    progress = min(1.0, (step - warmup) / max(1, total - warmup))
    return peak * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * progress)))


def train(settings: Training, trainer: Trainer, session: Session, state: dict | None) -> dict:
    """Train (or, from ``state``, resume) ``trainer.model`` to ``settings.steps``; returns the last log row."""
    model = trainer.model.to(session.device)
    ema = copy.deepcopy(model).eval()
    optimiser = torch.optim.AdamW(model.parameters(), lr=settings.lr, weight_decay=1e-4)
    step = 0
    if state is not None:
        model.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
        optimiser.load_state_dict(state["optimiser"])
        step = state["step"]
    network = torch.nn.parallel.DistributedDataParallel(model) if session.distributed else model
    clock = Clock(state["cpu_seconds"] if state is not None else 0.0)
    out, first = session.out, session.rank == 0

    def save_state():
        if not first:
            return
        out.mkdir(parents=True, exist_ok=True)
        with atomic_path(out / STATE_FILE) as temporary:
            torch.save({"training": settings.to_dict(), "config": trainer.model_config, "model": model.state_dict(),
                        "ema": ema.state_dict(), "optimiser": optimiser.state_dict(), "step": step,
                        "cpu_seconds": clock.cpu_seconds()}, temporary)
        trainer.save_model(ema, {"step": step, "cpu_seconds": clock.cpu_seconds(), "training": settings.to_dict()})

    last_validation = time.monotonic()
    logged: dict = {}
    with checkpointed_steps(save_state, session.checkpoint_minutes, session.stop_after) as (interrupted, step_done):
        while step < settings.steps and not agreed_stop(interrupted, session.distributed, session.device):
            generator = torch.Generator().manual_seed(settings.seed * 1_000_003 + step)
            for group in optimiser.param_groups:
                group["lr"] = learning_rate(step, settings.steps, settings.lr, settings.warmup)
            optimiser.zero_grad(set_to_none=True)
            losses = trainer.losses(step, generator, network)
            torch.nn.utils.clip_grad_norm_(model.parameters(), settings.clip)
            optimiser.step()
            with torch.no_grad():
                decay = min(settings.ema_decay, (1 + step) / (10 + step))  # warm-up: early averages forget the init
                for averaged, current in zip(ema.parameters(), model.parameters()):
                    averaged.lerp_(current, 1 - decay)
                for averaged, current in zip(ema.buffers(), model.buffers()):
                    averaged.copy_(current)
            step += 1
            logged = trainer.log_row(step, losses, optimiser.param_groups[0]["lr"], clock)
            if first and session.progress is not None:
                session.progress(step, settings.steps, logged)
            if first and (step % LOG_EVERY == 0 or step == settings.steps):
                append_json_line(out / METRICS_FILE, logged)
            due = time.monotonic() - last_validation > settings.validate_minutes * 60 or step == settings.steps
            if first and trainer.validate is not None and settings.validate_buildings and due:
                append_json_line(out / METRICS_FILE, {"step": step, **{key: logged[key] for key in CLOCK_KEYS if key in logged},
                                                      **trainer.validate(ema)})
                last_validation = time.monotonic()
            if step_done(step):
                break
    return logged


CLOCK_KEYS = ("seconds", "cpu_minutes")  # what a log row says of the time, repeated on its validation line


def agreed_stop(interrupted: threading.Event, distributed: bool, device) -> bool:
    """Whether to stop before the next step. Under torchrun every process stops after the same step: a signal
    may reach one worker only, or the workers during different steps, and one that stopped alone would leave
    the others in their next all-reduce (they fail there, losing what the first process had not saved)."""
    if not distributed:
        return interrupted.is_set()
    flag_tensor = torch.tensor([float(interrupted.is_set())], device=device)
    dist.all_reduce(flag_tensor, op=dist.ReduceOp.MAX)
    return bool(flag_tensor.item())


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
def checkpointed_steps(save_state, checkpoint_minutes: float, stop_after: int | None):
    """Saving and stopping around the loop. Within it, Ctrl-C or SIGTERM sets the yielded Event
    (catch_stop_signals), and the yielded ``step_done(step)``, called after each step, saves the run when
    ``checkpoint_minutes`` have passed since the last save and says whether ``stop_after`` steps are done.
    Leaving it without an error saves the run once more; either way the signal handlers are put back."""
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
        restore_signals()


def append_json_line(path: Path, row: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as handle:
        handle.write(json.dumps(row) + "\n")

