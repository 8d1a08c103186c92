"""The training runs' settings, one frozen dataclass per trainer (no torch: the command lines read their
defaults). A run's state stores its settings whole (``to_dict``, plain lists and dicts); a resume rebuilds
them (``from_dict``) and ``run_settings`` refuses, in one line, settings asked for that differ."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

from ..errors import EngineError
from ..nets.config import CONFIGS, ModelConfig, RoofNetConfig

# Flags whose name is not the setting's own.
FLAGS = {"batch_size": "--batch", "model": "--config/--objective", "network": "--resolution"}


@dataclass(frozen=True)
class Training:
    """What both trainers are given: the data, the schedule and the learning curve's sampling. Folders are
    kept resolved, so that a resume compares them as folders."""
    data: str
    extra_data: tuple = ()  # prepared generated sets whose every building joins the training split
    init: str | None = None  # a checkpoint to fine-tune instead of starting from random weights
    steps: int = 20000
    batch_size: int = 8
    lr: float = 2e-3  # the peak learning rate
    warmup: int = 200
    ema_decay: float = 0.999
    clip: float = 1.0  # the gradient norm's limit
    seed: int = 0
    validate_minutes: float = 10.0
    validate_buildings: int = 8  # 0 turns the learning curve off

    def __post_init__(self):
        check_numbers(self)
        object.__setattr__(self, "data", resolved(self.data))
        object.__setattr__(self, "extra_data", tuple(resolved(extra) for extra in self.extra_data))
        object.__setattr__(self, "init", None if self.init is None else resolved(self.init))

    def to_dict(self) -> dict:
        return {item.name: to_plain(getattr(self, item.name)) for item in fields(self)}

    @classmethod
    def from_dict(cls, data: dict) -> "Training":
        return cls(**data)


# Each number's range: (lowest, highest, whether the lowest itself is allowed); NaN and infinity never are. The
# highest keep a run's arithmetic finite: a learning rate of 1e308 makes the weights infinite at the first step
# (none above 10 trains), a seed feeds the generator of each step (seed * 1_000_003 + step, under 2**64) and
# numpy's (under 2**32), a batch of 10**9 buildings is an allocation no machine makes.
RANGES = {"steps": (1, 10**9, True), "batch_size": (1, 4096, True), "lr": (0.0, 10.0, True),
          "warmup": (0, 10**9, True), "ema_decay": (0.0, 1.0, True), "clip": (0.0, None, False),
          "seed": (0, 2**32 - 1, True), "validate_minutes": (0.0, None, False), "validate_buildings": (0, 10**6, True),
          "mask_given": (0.0, 1.0, True), "real_share": (0.0, 1.0, True), "negative_share": (0.0, 1.0, True),
          "degrade": (0.0, 1.0, True), "validate_real": (0, 10**6, True)}


def check_numbers(settings) -> None:
    """One EngineError naming the flag of the first number that is not finite or not in its RANGES."""
    for item in fields(settings):
        value = getattr(settings, item.name)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            continue
        if not math.isfinite(value):
            raise EngineError(f"{flag(item.name)} must be a finite number, not {value}")
        low, high, low_allowed = RANGES.get(item.name, (None, None, True))
        if low is not None and (value < low or value == low and not low_allowed):
            raise EngineError(f"{flag(item.name)} must be {'at least' if low_allowed else 'above'} {low}, not {value}")
        if high is not None and value > high:
            raise EngineError(f"{flag(item.name)} must be at most {high}, not {value}")


def resolved(path) -> str:
    return str(Path(path).resolve())


def to_plain(value):
    """A setting as the state stores it: plain lists and dicts (a nested configuration by its to_dict)."""
    if hasattr(value, "to_dict"):
        return value.to_dict()
    return list(value) if isinstance(value, tuple) else value


def flag(name: str) -> str:
    return FLAGS.get(name, "--" + name.replace("_", "-"))


def run_settings(kind: type, out: Path, state: dict | None, asked) -> Training:
    """The settings of a run: ``asked`` (a ``kind``, or a mapping of its fields) for a new one; for a resumed
    one (``state``) its stored settings, which the ones ``asked`` (a mapping: only those named) must match."""
    if state is None:
        return asked if isinstance(asked, kind) else kind(**dict(asked or {}))
    stored = kind.from_dict(state["training"])
    asked = asked.to_dict() if isinstance(asked, kind) else dict(asked or {})
    wanted = kind.from_dict({**stored.to_dict(), **{name: to_plain(value) for name, value in asked.items()}})
    differing = [name for name in asked if getattr(wanted, name) != getattr(stored, name)]
    if differing:
        told = "; ".join("{} {}, not {}".format(flag(name), *shown(getattr(stored, name), getattr(wanted, name)))
                         for name in differing)
        raise EngineError(f"--resume: {out} was trained with {told}: give its {' and '.join(map(flag, differing))} "
                          "to continue it, or leave them out")
    return stored


def shown(stored, wanted) -> tuple[str, str]:
    """Two values of a setting as a message shows them; of a configuration, the entries that differ."""
    if hasattr(stored, "to_dict") and hasattr(wanted, "to_dict"):
        a, b = stored.to_dict(), wanted.to_dict()
        keys = [key for key in a if a[key] != b.get(key)]
        return tuple(", ".join(f"{key}={side.get(key)}" for key in keys) for side in (a, b))
    return tuple(" ".join(map(str, value)) or "(none)" if isinstance(value, tuple) else str(value)
                 for value in (stored, wanted))


@dataclass(frozen=True)
class RefinementTraining(Training):
    """``python -m engine train``: the refinement network ``model`` (its configuration, objective included),
    started from the extrusion of the field of ``roofnet`` (a roof-network checkpoint) or, without one, from
    the mask's hip rule."""
    model: ModelConfig = CONFIGS["aim2pc"]
    roofnet: str | None = None
    augment: bool = True  # the 8 flips and quarter turns of every training building

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "roofnet", None if self.roofnet is None else resolved(self.roofnet))

    @classmethod
    def from_dict(cls, data: dict) -> "RefinementTraining":
        return cls(**{**data, "model": ModelConfig.from_dict(data["model"])})


def objective_overrides(objective: str | None) -> dict:
    """Configuration changes for an objective: chamfer trains, and so samples, one step from the clean start
    (what ``aim2pc_refine`` is)."""
    if objective == "chamfer":
        return {"objective": objective, "start_t": 1, "start_noise": 0.0, "sampler_steps": 1}
    return {"objective": objective} if objective else {}


@dataclass(frozen=True)
class RoofNetTraining(Training):
    """``python -m engine train-roof``. ``network`` (an engine.nets.roofnet.RoofNetConfig; None: the default
    one, or ``init``'s). Generated data (``extra_data``) is mixed in by ``extra_share``, the fraction of each
    batch drawn from it (None: as many as its share of the buildings), until ``extra_until``, the fraction of
    the steps after which batches come from ``data`` alone; ``extra_height_weight`` "rise" weighs a
    generated row's height error by its roof's rise (height_weights), and ``extra_gradient_cap`` bounds the
    generated rows' pull (capped_step). ``mask_given``: the fraction of rows whose mask is an input.

    ``real_data`` (a folder laid out as ../shared/realworld-train, its index.csv) adds real imagery of
    other sensors: ``real_share`` of each batch are building-centred crops of its tiles and
    ``negative_share`` crops with no building at the centre (of its tiles and drawn), whose target is an
    empty mask; they teach only the mask. Its held-out sources (engine.data.realworld.HELD_OUT_SOURCES)
    are never trained on; ``validate_real`` of their crops join the learning curve; ``real_user_crops``
    adds their houses cut as users cut them (centred and off-centre windows, RGB and 16-bit single band:
    engine.training.user_crops) to the building crops. ``degrade``: the
    probability that a row passes through engine.data.degrade's sensor chain."""
    steps: int = 3600
    batch_size: int = 16
    warmup: int = 100
    ema_decay: float = 0.998
    validate_minutes: float = 5.0
    validate_buildings: int = 48
    network: object = None
    mask_given: float = 0.5
    extra_share: float | None = None
    extra_until: float = 1.0
    extra_height_weight: str = "even"
    extra_gradient_cap: float | None = None
    real_data: str | None = None
    real_share: float = 0.0
    negative_share: float = 0.0
    degrade: float = 0.0
    validate_real: int = 96
    real_user_crops: bool = False

    @classmethod
    def from_dict(cls, data: dict) -> "RoofNetTraining":
        network = data.get("network")
        return cls(**{**data, "network": None if network is None else RoofNetConfig.from_dict(network)})

    def __post_init__(self):
        super().__post_init__()
        object.__setattr__(self, "real_data", None if self.real_data is None else resolved(self.real_data))
        if (self.real_share or self.negative_share) and self.real_data is None:
            raise EngineError("--real-share and --negative-share draw from real tiles: give --real-data "
                              "REALWORLD_TRAIN_FOLDER (with its index.csv) or drop them")
        if self.real_share + self.negative_share >= 1.0:
            raise EngineError(f"--real-share {self.real_share} and --negative-share {self.negative_share} leave no "
                              "room for --data's buildings: their sum must be below 1")
        if self.extra_height_weight not in HEIGHT_WEIGHTS:
            raise EngineError(f"--extra-height-weight {self.extra_height_weight!r} is unknown: choose one of "
                              f"{', '.join(HEIGHT_WEIGHTS)}")
        if self.extra_share is not None and not 0.0 <= self.extra_share <= 1.0:
            raise EngineError(f"--extra-share {self.extra_share} is not a fraction: give a value from 0 to 1")
        if self.extra_gradient_cap is not None and not self.extra_gradient_cap > 0.0:
            raise EngineError(f"--extra-gradient-cap {self.extra_gradient_cap} is not a ratio of gradient norms: give "
                              "a value above 0")
        if not 0.0 <= self.extra_until <= 1.0:
            raise EngineError(f"--extra-until {self.extra_until} is not a fraction of the steps: give a value from 0 "
                              "to 1")
        mixing = [flag(name) for name, given in (("extra_share", self.extra_share is not None),
                                                 ("extra_until", self.extra_until != 1.0),
                                                 ("extra_height_weight", self.extra_height_weight != "even"),
                                                 ("extra_gradient_cap", self.extra_gradient_cap is not None))
                  if given]
        if mixing and not self.extra_data:
            raise EngineError(f"{' and '.join(mixing)}: these mix in generated data, but no --extra-data was given: "
                              "add --extra-data GENERATED_PREPARED or drop them")


HEIGHT_WEIGHTS = ("even", "rise")
