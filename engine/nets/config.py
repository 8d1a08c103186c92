"""Model configurations, named after the systems they reproduce.

A checkpoint stores its configuration as a plain dict, so loading never needs
flags to match what was trained.

- ``pc2``: plain DDPM, image features projected onto the points (PC²);
- ``ccd3dr``: centred DDPM (CDPM), image features (CCD-3DR);
- ``aim2pc``: CDPM with image features, the building mask and the masked
  Sobel map (AIM2PC), denoising from the noised start at ``start_t``;
- ``aim2pc_refine``: the same network trained, and so sampled, as one
  deterministic step from the clean start (the roof network's extrusion),
  its loss the two-way Chamfer distance to the truth: the shipped
  refinement (docs/models.md). It takes 1 step, or 0 for the start alone. Our default differs from the paper in two measured
  ways (docs/training.md, "Training the refinement"): it predicts x0 rather than the noise, and its
  reverse process starts from the noised hip-roof extrusion of the mask at
  ``start_t`` instead of pure noise at T; and it also projects that hip
  roof's height map onto the points (``prior_height``), so every roof point
  knows where the prior puts it.
"""
from __future__ import annotations

import math
import reprlib
from dataclasses import MISSING, asdict, dataclass, fields, replace

from ..errors import EngineError

CONDITIONING_CHANNELS = ("features", "mask", "sobel", "rgb", "prior_height")
OBJECTIVES = ("denoise", "prior_projection", "chamfer")
# Each number's range, inclusive: a checkpoint's configuration is read from its file, and a crafted one (a width of
# 10**6) would ask terabytes before any weight is read. Far beyond what any configuration here trains with.
MODEL_LIMITS = {"start_t": (1, 100_000), "start_noise": (0.0, 1.0), "timesteps": (1, 100_000),
                "beta_start": (0.0, 1.0), "beta_end": (0.0, 1.0), "width": (1, 512), "voxel_resolution": (1, 64),
                "blocks": (1, 32), "feature_channels": (1, 512), "condition_size": (8, 1024), "splat_radius": (0, 16),
                "depth_tolerance": (0.0, 10.0), "train_points": (1, 1_000_000), "sampler_steps": (0, 100_000)}
ROOFNET_LIMITS = {"resolution": (8, 1024), "widths": (1, 1024), "groups": (1, 1024), "output_size": (8, 4096),
                  "presence_threshold": (0.0, 1.0)}


def check_config_fields(config, limits: dict, what: str) -> None:
    """One EngineError naming the first field of ``config`` that is not of its default's kind (true or false, a
    whole number, a number, text, a list of them) or outside its ``limits``; a list's items are checked each."""
    for item in fields(config):
        value, default = getattr(config, item.name), item.default
        kind = str if default is MISSING else type(default)
        values, items = (value, type(default[0])) if kind is tuple else ((value,), kind)
        if kind is tuple and not isinstance(value, tuple):
            problem = f"must be a list of {'names' if items is str else 'numbers'}"
        elif items is bool and not all(isinstance(v, bool) for v in values):
            problem = "must be true or false"
        elif items is int and not all(isinstance(v, int) and not isinstance(v, bool) for v in values):
            problem = "must be a whole number" + ("s" if kind is tuple else "")
        elif items is float and not all(isinstance(v, (int, float)) and not isinstance(v, bool) and
                                        math.isfinite(v) for v in values):
            problem = "must be a finite number"
        elif items is str and not all(isinstance(v, str) for v in values):
            problem = "must be text" if kind is str else "must be a list of names"
        elif item.name in limits and not all(limits[item.name][0] <= v <= limits[item.name][1] for v in values):
            low, high = limits[item.name]
            problem = f"must lie in {low}..{high}"
        else:
            continue
        raise EngineError(f"{what}: {item.name} {problem}, not {reprlib.repr(value)}")


def listed(value):
    """A list from a stored configuration as the dataclass keeps it (a tuple); anything else as it is, for the
    field check to name."""
    return tuple(value) if isinstance(value, list) else value


@dataclass(frozen=True)
class ModelConfig:
    name: str
    diffusion: str = "cdpm"  # "ddpm" | "cdpm" (centred)
    conditioning: tuple = ("features",)
    prediction: str = "epsilon"  # "epsilon" | "x0"
    start: str = "noise"  # "noise" (at T) | "prior" (noised hip-roof extrusion at start_t)
    start_t: int = 1000  # prior start: training covers timesteps below this, sampling starts here by default
    start_noise: float = 1.0  # prior start: how much of the forward noise at start_t is added to the prior
    # "denoise": x_t is the noised ground truth (DDPM). "prior_projection": x_t is the noised prior cloud
    # and x0 the ground-truth point nearest to each prior point: the network learns the correction it is used for.
    # "chamfer": x_t is the clean prior cloud at t = 0 (one deterministic step, as the default samples) and the
    # loss is the two-way Chamfer distance of the output to the truth, so coverage counts as well as closeness.
    objective: str = "denoise"
    timesteps: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02
    # Network: chosen by measurement on 2 CPU cores (bench/speed/network_speed.py), not copied from GPU papers.
    width: int = 32
    voxel_resolution: int = 16
    blocks: int = 3
    feature_channels: int = 16
    condition_size: int = 112
    camera: str = "orthographic"
    splat_radius: int = 1
    depth_tolerance: float = 0.05
    train_points: int = 2048
    sampler: str = "ddim"
    sampler_steps: int = 50

    def __post_init__(self):
        check_config_fields(self, MODEL_LIMITS, f"config {self.name}")
        if self.diffusion not in ("ddpm", "cdpm"):
            raise EngineError(f"config {self.name}: diffusion must be ddpm or cdpm, not {self.diffusion!r}")
        if self.prediction not in ("epsilon", "x0"):
            raise EngineError(f"config {self.name}: prediction must be epsilon or x0, not {self.prediction!r}")
        if self.objective not in OBJECTIVES:
            raise EngineError(f"config {self.name}: objective must be one of {', '.join(OBJECTIVES)}")
        if self.objective != "denoise" and self.start != "prior":
            raise EngineError(f"config {self.name}: the {self.objective} objective needs start = prior")
        if self.start not in ("noise", "prior"):
            raise EngineError(f"config {self.name}: start must be noise or prior, not {self.start!r}")
        unknown = set(self.conditioning) - set(CONDITIONING_CHANNELS)
        if unknown:
            raise EngineError(f"config {self.name}: unknown conditioning {sorted(unknown)}")
        if not 1 <= self.start_t <= self.timesteps:
            raise EngineError(f"config {self.name}: start_t must lie in 1..{self.timesteps}")

    @property
    def centred(self) -> bool:
        return self.diffusion == "cdpm"

    @property
    def supported_steps(self) -> range:
        """The reverse steps this configuration can sample: 0 (the start alone) to start_t from a prior
        start, 1 to T from noise; one step (or 0) for the chamfer objective, which learns that step alone."""
        if self.objective == "chamfer":
            return range(0, 2)
        return range(0, self.start_t + 1) if self.start == "prior" else range(1, self.timesteps + 1)

    @property
    def uses_mask(self) -> bool:
        return "mask" in self.conditioning or "sobel" in self.conditioning or self.start == "prior"

    def to_dict(self) -> dict:
        data = asdict(self)
        data["conditioning"] = list(self.conditioning)
        return data

    @classmethod
    def from_dict(cls, data: dict) -> "ModelConfig":
        if not isinstance(data, dict) or not isinstance(data.get("name"), str):
            raise EngineError(f"config {reprlib.repr(data)} is not a configuration with its name")
        known = {f.name for f in fields(cls)}
        return cls(**{key: listed(value) for key, value in data.items() if key in known})


CONFIGS = {
    "pc2": ModelConfig(name="pc2", diffusion="ddpm", conditioning=("features",)),
    "ccd3dr": ModelConfig(name="ccd3dr", diffusion="cdpm", conditioning=("features",)),
    "aim2pc": ModelConfig(name="aim2pc", diffusion="cdpm", conditioning=("features", "mask", "sobel", "prior_height"),
                          prediction="x0", start="prior", start_t=50, start_noise=0.0, sampler_steps=20),
    "aim2pc_refine": ModelConfig(name="aim2pc_refine", diffusion="cdpm",
                                 conditioning=("features", "mask", "sobel", "prior_height"), prediction="x0",
                                 start="prior", start_t=1, start_noise=0.0, objective="chamfer", sampler_steps=1),
}


def get_config(name: str, **overrides) -> ModelConfig:
    if name not in CONFIGS:
        raise EngineError(f"unknown configuration {name!r}: choose one of {', '.join(CONFIGS)}")
    return replace(CONFIGS[name], **overrides) if overrides else CONFIGS[name]


# The roof network's (engine.nets.roofnet), here without torch: python -m engine train-roof --help shows it.
@dataclass(frozen=True)
class RoofNetConfig:
    resolution: int = 112  # the network's working size; the outputs come at the letterbox's size
    widths: tuple = (24, 48, 96, 192)
    groups: int = 8
    output_size: int = 224
    # A presence head (engine.nets.roofnet.PresenceHead): whether a building stands at the centre at all.
    presence_head: bool = False
    # The least presence (engine.roof.reading: the presence head's probability, or without a head the 10th
    # percentile of the mask's probability over the building found) at which a reading is taken for a building;
    # under it the image is refused. Chosen on the validation split (engine.training.presence). 0: no check, for
    # a network without a head, whose mask alone does not separate images with no building from real imagery of
    # other sources (ign_bresse's houses score 0.68 to 0.95, grass and roads 0.68 to 0.83).
    presence_threshold: float = 0.0

    def __post_init__(self):
        check_config_fields(self, ROOFNET_LIMITS, "roof network config")
        if not self.widths or any(width % self.groups for width in self.widths):
            raise EngineError(f"roof network config: widths {list(self.widths)} must each be a multiple of groups "
                              f"{self.groups}")

    def to_dict(self) -> dict:
        return {key: list(value) if isinstance(value, tuple) else value for key, value in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict) -> "RoofNetConfig":
        if not isinstance(data, dict):
            raise EngineError(f"roof network config {reprlib.repr(data)} is not a configuration")
        return cls(**{key: listed(value) for key, value in data.items() if key in cls.__dataclass_fields__})
