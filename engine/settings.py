"""The options users give the engine's entry points, each described and checked in one place.

One dataclass per entry point that users call with options (``ReconstructSettings``, ``BatchSettings``,
``PrepareSettings``, ``EvaluateSettings``). Each field's ``Setting`` (its metadata) is the registry record:
the command line's flag and help, and the check of its value. ``__post_init__`` checks every field and
raises ``SettingError`` naming the field, so the message is the same from any caller: the command line
shows it with the flag (``--points must be at least 16, not 3``), the add-on with its panel's label.

No torch here (numpy at most): ``python -m engine COMMAND --help`` builds its flags from these records.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Callable

from .core.camera import IMAGE_SIZE
from .errors import EngineError

SAMPLERS = ("ddpm", "ddim")
DEVICES = ("cpu", "cuda")
ROOF_SOURCES = ("network", "hip")
MASK_SOURCES = ("label", "network")
SPLITS = ("train", "val")
MIN_POINTS = 16  # fewer points than this make no building
# batch: the training crops' margin, about 17 px around a 340 px building on every side
MARGIN_SHARE = 0.05
BATCH_SIZE = 8  # buildings through the network in one call (about 2x faster per building than one at a time)
PREPARED_POINTS = 10000  # ground-truth points per prepared building


class SettingError(EngineError):
    """A setting's value that cannot be used. ``setting``: its name (the keyword, the dataclass field);
    ``problem``: what is wrong, worded to follow the setting's name, its flag or its panel label."""

    def __init__(self, setting: str, problem: str):
        self.setting, self.problem = setting, problem
        super().__init__(f"{setting.replace('_', ' ')} {problem}")

    def named(self, label: str) -> str:
        """The message with the setting called ``label`` (a flag, a panel's field)."""
        return f"{label} {self.problem}"


@dataclass(frozen=True)
class Setting:
    """One option: its flag and help on the command line, its check (value -> the problem, or None), and
    the rest of what argparse needs (type, choices, metavar, action)."""

    flag: str
    help: str | None = None
    check: Callable | None = None
    arguments: dict = field(default_factory=dict)


def setting(default, flag: str, help: str | None = None, check: Callable | None = None, **arguments):
    """A settings dataclass field with its registry record."""
    record = Setting(flag, help, check, arguments)
    if isinstance(default, dict):
        return field(default_factory=lambda: dict(default), metadata={"setting": record})
    return field(default=default, metadata={"setting": record})


def at_least(low):
    return lambda value: None if value is None or value >= low else f"must be at least {low}, not {value}"


def one_of(choices):
    return lambda value: (None if value is None or value in choices else
                          f"{value!r} is unknown: use one of {', '.join(choices)}")


def positive(value):
    return None if value is None or value > 0 else f"must be a positive number, not {value}"


def fraction(value):
    return None if value is None or 0.0 <= value <= 1.0 else f"must lie in 0..1, not {value}"


def check_fields(settings) -> None:
    """Raise ``SettingError`` for the first field whose value its check refuses."""
    for item in fields(settings):
        record = item.metadata.get("setting")
        problem = record.check(getattr(settings, item.name)) if record and record.check else None
        if problem:
            raise SettingError(item.name, problem)


def flag_of(settings_class, name: str) -> str:
    return settings_class.__dataclass_fields__[name].metadata["setting"].flag


# The user's heights in metres, for reconstruct and batch (engine.geo.heights.building_heights: these win over
# all else; it checks them, as it checks a footprint's).
def eave_height():
    return setting(None, "--eave-height", "eave height in metres (needs a GSD)", type=float, metavar="M")


def ridge_height():
    return setting(None, "--ridge-height", "ridge (roof top) height in metres", type=float, metavar="M")


def storeys():
    return setting(None, "--storeys", "number of storeys (eave at 3 m per storey)", type=float)


class Checked:
    """Settings checked when made."""

    def __post_init__(self):
        check_fields(self)


@dataclass
class ReconstructSettings(Checked):
    """``engine.pipeline.reconstruct``'s options."""

    points: int = setting(10000, "--points", check=at_least(MIN_POINTS), type=int)
    sampler: str | None = setting(None, "--sampler", "default: the checkpoint's", one_of(SAMPLERS), choices=SAMPLERS)
    steps: int | None = setting(None, "--steps", "DDIM steps (default: the checkpoint's)", at_least(0), type=int)
    seed: int = setting(0, "--seed", type=int)
    device: str = setting("cpu", "--device", check=one_of(DEVICES), choices=DEVICES)
    roof: str = setting("network", "--roof", "where the start's roof comes from: read from the image (default) or "
                        "the mask's hip rule", one_of(ROOF_SOURCES), choices=ROOF_SOURCES)
    gsd: float | None = setting(None, "--gsd", "ground sampling distance in metres per pixel: output in metres",
                                positive, type=float)
    eave_height: float | None = eave_height()
    ridge_height: float | None = ridge_height()
    storeys: float | None = storeys()

    def __post_init__(self):
        super().__post_init__()
        if self.gsd is None and any(value is not None for value in (self.eave_height, self.ridge_height,
                                                                    self.storeys)):
            raise SettingError("gsd", "is needed for heights in metres: give the image's ground sampling "
                                      "distance (metres per pixel) or a georeferenced image")


@dataclass
class BatchSettings(Checked):
    """What a batch building's result depends on (``engine.batch.Settings``); resume redoes a building whose
    record has other settings, so these fields are its records' ``settings``."""

    points: int = setting(10000, "--points", check=at_least(MIN_POINTS), type=int)
    seed: int = setting(0, "--seed", type=int)
    checkpoint: str | None = setting(None, "--checkpoint", "a model checkpoint (default: the bundled model)")
    margin: float | None = setting(  # None: MARGIN_SHARE of its larger side; %%: argparse %-formats help
        None, "--margin", f"pixels around each footprint (default: {MARGIN_SHARE * 100:.0f}%% of its larger side)",
        type=float, metavar="PX")
    eave_height: float | None = eave_height()
    ridge_height: float | None = ridge_height()
    storeys: float | None = storeys()
    fields: dict = field(default_factory=dict)  # the footprint properties to read heights from (the --*-field flags)
    batch_size: int = setting(BATCH_SIZE, "--batch-size", "buildings per network call", at_least(1), type=int)
    mesh: bool = setting(False, "--mesh", "also write each building's LoD2 solid (buildings/ID.glb) and the "
                         "block's (block.glb)", action="store_true")
    cityjson: bool = setting(False, "--cityjson", "also write each building's LoD2 solid as CityJSON 2.0 in the "
                             "image's CRS (buildings/ID.city.json) and the block's (block.city.json)",
                             action="store_true")


@dataclass
class PrepareSettings(Checked):
    """``engine.data.prepare.prepare_dataset``'s options."""

    points: int = setting(PREPARED_POINTS, "--points", "ground-truth points per building (10000)", at_least(1),
                          type=int)
    size: int = setting(IMAGE_SIZE, "--size", f"stored image size in pixels ({IMAGE_SIZE})", at_least(8),
                        type=int)
    workers: int | None = setting(None, "--workers", "worker processes (default: all CPU cores)", type=int)
    limit: int | None = setting(None, "--limit", "prepare only the first K buildings by name", at_least(1), type=int)
    strict: bool = setting(False, "--strict", "exit non-zero when any building is skipped", action="store_true")


@dataclass
class EvaluateSettings(Checked):
    """``engine.training.evaluate.evaluate``'s options (``evaluate_pipeline`` takes those after ``limit``)."""

    split: str = setting("val", "--split", check=one_of(SPLITS), choices=SPLITS)
    limit: int | None = setting(None, "--limit", type=int)
    points: int = setting(10000, "--points", check=at_least(MIN_POINTS), type=int)
    sampler: str | None = setting(None, "--sampler", check=one_of(SAMPLERS), choices=SAMPLERS)
    steps: int | None = setting(None, "--steps", check=at_least(0), type=int)
    seed: int = setting(0, "--seed", type=int)
    device: str = setting("cpu", "--device", check=one_of(DEVICES), choices=DEVICES)
    batch: int = setting(4, "--batch", "buildings sampled together", at_least(1), type=int)
    start_t: int | None = setting(None, "--start-t", "prior start: the first timestep (default: the checkpoint's)",
                                  type=int)
    start_noise: float | None = setting(None, "--start-noise", "prior start: share of the forward noise added (0..1)",
                                        fraction, type=float)
    roof: str = setting("network", "--roof", "the start's roof: read by the roof network (default) or the hip rule "
                        "of the mask", one_of(ROOF_SOURCES), choices=ROOF_SOURCES)
    masks: str = setting("label", "--masks", "the label masks (default) or the roof network's automatic masks",
                         one_of(MASK_SOURCES), choices=MASK_SOURCES)
