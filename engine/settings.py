"""The options users give the engine's entry points, each described and checked in one place.

One dataclass per entry point that users call with options (``ReconstructSettings``, ``BatchSettings``,
``BatchRun``, ``PrepareSettings``, ``EvaluateSettings``). Each field's ``Setting`` (its metadata) is the registry record:
the command line's flag and help, and the check of its value. ``__post_init__`` checks every field and
raises ``SettingError`` naming the field, so the message is the same from any caller: the command line
shows it with the flag (``--points must be at least 16, not 3``), the add-on with its panel's label.

No torch here (numpy at most): ``python -m engine COMMAND --help`` builds its flags from these records.
"""
from __future__ import annotations

import math
from datetime import datetime, timezone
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
MAX_POINTS = 1_000_000  # more would not fit the network's memory on a workstation
MAX_SEED = 2**32 - 1  # numpy's and torch's seeds both take 0..2**32-1
# The training crops' margin (of the building's larger side, each side): a RoofGraphDataset building spans 204 of
# its square's 224 pixels (all 319 validation buildings, 10th to 90th percentile 0.911 to 0.915 of the side).
# batch frames each footprint with it, engine.data.realworld each real tile's building, the roof reading its re-read.
MARGIN_SHARE = 0.05
BATCH_SIZE = 8  # buildings through the network in one call (about 2x faster per building than one at a time)
PREPARED_POINTS = 10000  # ground-truth points per prepared building
# Ground sampling distances (metres per pixel) taken without --force-gsd: from 5 mm (close-range drone) to
# 5 m (coarse satellite); outside, a GSD is almost always a unit mistake (cm, feet, degrees). Forced, the
# wider range still keeps coordinates and CityJSON's millimetre grid meaningful.
GSD_RANGE = (0.005, 5.0)
FORCED_GSD_RANGE = (1e-4, 1e3)
PLAUSIBLE_GSD = (0.02, 2.0)  # metres per pixel: aerial and satellite orthophotos; outside, used but warned of
MAX_HEIGHT = 1000.0  # metres: no building is taller (and float32 coordinates stay exact enough)
MAX_STOREYS = 300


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


def in_range(low, high):
    return up_to(high, at_least(low))


def one_of(choices):
    return lambda value: (None if value is None or value in choices else
                          f"{value!r} is unknown: use one of {', '.join(choices)}")


def positive(value):
    return None if value is None or value > 0 else f"must be a positive number, not {value}"


def up_to(high, check):
    """``check``, and a value at most ``high``."""
    return lambda value: check(value) or (None if value is None or value <= high else
                                          f"must be at most {high}, not {value}")


def finite(value):
    """A number, not NaN or infinity (every setting's first check: ``check_fields``)."""
    if isinstance(value, float) and not math.isfinite(value):
        return f"must be a finite number, not {value}"
    return None


def fraction(value):
    return None if value is None or 0.0 <= value <= 1.0 else f"must lie in 0..1, not {value}"


def check_fields(settings) -> None:
    """Raise ``SettingError`` for the first field whose value its check refuses (NaN and infinity always)."""
    for item in fields(settings):
        record = item.metadata.get("setting")
        value = getattr(settings, item.name)
        problem = finite(value) or (record.check(value) if record and record.check else None)
        if problem:
            raise SettingError(item.name, problem)


def flag_of(settings_class, name: str) -> str:
    return settings_class.__dataclass_fields__[name].metadata["setting"].flag


# The user's heights in metres, for reconstruct and batch (engine.heights.rule.building_heights: these win over
# all else); checked here, before any building, by UserHeights.
def eave_height():
    return setting(None, "--eave-height", "eave height in metres (needs a GSD)", up_to(MAX_HEIGHT, positive),
                   type=float, metavar="M")


def ridge_height():
    return setting(None, "--ridge-height", "ridge (roof top) height in metres", up_to(MAX_HEIGHT, positive),
                   type=float, metavar="M")


def storeys():
    return setting(None, "--storeys", "number of storeys (eave at 3 m per storey)", up_to(MAX_STOREYS, positive),
                   type=float)


# Heights from the image (engine.heights.shadows): the rule's choice and the sun, for reconstruct and batch; checked
# together by ImageHeights.
HEIGHT_RULES = ("image", "default")


def heights_rule():
    return setting(None, "--heights", "where heights come from when neither you nor the footprint's attributes "
                   "give them: the building's shadow in the image, or the default (2 storeys, 30 degree roof); "
                   "default: image when the sun's elevation is known (--sun-elevation or --sun-time)",
                   one_of(HEIGHT_RULES), choices=HEIGHT_RULES)


def sun_azimuth():
    return setting(None, "--sun-azimuth", "the sun's azimuth in degrees clockwise from north (image up) "
                   "(default: from --sun-time, else solved from the buildings' shadows)", in_range(0.0, 360.0),
                   type=float, metavar="DEG")


def sun_elevation():
    return setting(None, "--sun-elevation", "the sun's elevation above the horizon in degrees, for heights from "
                   "shadows", lambda value: None if value is None or 0 < value < 90 else
                   f"must lie between 0 and 90 degrees, not {value}", type=float, metavar="DEG")


def parse_time(text: str) -> datetime:
    """An ISO 8601 date and time ("2021-06-14T10:32:00Z", "2021-06-14 10:32"; UTC unless it carries an offset)."""
    try:
        when = datetime.fromisoformat(str(text).strip().replace("Z", "+00:00"))
    except ValueError:
        raise EngineError(f"sun time {text!r} is not an ISO date and time: give it as 2021-06-14T10:32:00Z "
                          f"(UTC)") from None
    return when.replace(tzinfo=timezone.utc) if when.tzinfo is None else when.astimezone(timezone.utc)


def parsed_by(parse, problem: str):
    """A setting's check: None where the value is unset or ``parse`` reads it, else the value and ``problem``."""
    def check(value):
        if value is None:
            return None
        try:
            parse(value)
        except EngineError:
            return f"{value!r} {problem}"
        return None
    return check


check_sun_time = parsed_by(parse_time, "is not an ISO date and time: give it as 2021-06-14T10:32:00Z (UTC)")


def sun_time():
    return setting(None, "--sun-time", "when the image was taken (ISO date and time, UTC unless it has an "
                   "offset): the sun's azimuth and elevation from it and the image's place", check_sun_time,
                   metavar="ISO")


def parse_date(text: str):
    """An ISO date ("2021-06-14"): the day the image was taken, its time unknown."""
    from datetime import date

    try:
        return date.fromisoformat(str(text).strip())
    except ValueError:
        raise EngineError(f"sun date {text!r} is not an ISO date: give it as 2021-06-14") from None


check_sun_date = parsed_by(parse_date, "is not an ISO date: give it as 2021-06-14")


def sun_date():
    return setting(None, "--sun-date", "the day the image was taken, its time unknown (YYYY-MM-DD): the time is "
                   "the one at which the sun had the azimuth the shadows show, at the image's place, and so gives "
                   "the elevation (--sun-elevation wins)", check_sun_date, metavar="DATE")


HEIGHT_CORRECTIONS = ("learned", "none")


def height_correction():
    # none by default: on the real IGN sets the learned correction made the image's heights worse (under the
    # sun solved from their LiDAR, top RMSE 2.07 m against 1.04 m as read: bench.results.real_sun)
    return setting("none", "--height-correction", "the shadow's heights as read (none) or moved by the learned "
                   "correction of the reader's error, trained on generated buildings (learned; worse on real "
                   "orthophotos so far)",
                   one_of(HEIGHT_CORRECTIONS), choices=HEIGHT_CORRECTIONS)


def view_azimuth():
    return setting(None, "--view-azimuth", "where the camera was, seen from the buildings, degrees clockwise from "
                   "north (a satellite's azimuth): roofs lean the other way off their footprints (default: from the "
                   "image's metadata, else solved from the buildings' leans)", in_range(0.0, 360.0), type=float,
                   metavar="DEG")


def view_off_nadir():
    return setting(None, "--view-off-nadir", "the view's angle from straight down at the ground, degrees (90 less "
                   "a satellite's elevation; default: from the metadata, else solved against the shadows' heights)",
                   lambda value: None if value is None or 0 <= value < 60 else
                   f"must lie between 0 and 60 degrees, not {value}", type=float, metavar="DEG")


def latitude():
    return setting(None, "--latitude", "the place, for --sun-time or --sun-date (default: the georeferenced "
                   "image's centre)",
                   in_range(-90.0, 90.0), type=float, metavar="DEG")


def longitude():
    return setting(None, "--longitude", "the place, for --sun-time or --sun-date (east positive)", in_range(-180.0, 180.0),
                   type=float, metavar="DEG")


# A surface model for the heights (engine.heights.surface), for batch (and reconstruct with a georeferenced image):
# one of an nDSM, a DSM with its DTM, or a LiDAR cloud (check_surface_model).
def ndsm():
    return setting(None, "--ndsm", "a raster of heights above the ground (nDSM, GeoTIFF): each building's eave and "
                   "top read inside its footprint, before the attributes and the image", metavar="FILE")


def dsm():
    return setting(None, "--dsm", "a raster of the surface's altitudes (DSM), with --dtm: heights are their "
                   "difference, and the DTM gives each building's ground altitude", metavar="FILE")


def dtm():
    return setting(None, "--dtm", "the ground's altitudes (DTM) for --dsm", metavar="FILE")


def lidar():
    return setting(None, "--lidar", "a LiDAR cloud (LAS/LAZ; classified ground 2, building 6, or ground-filtered "
                   "from its lowest returns): heights and ground altitudes from its points", metavar="FILE")


def heights_above_ground():
    return setting(False, "--heights-above-ground", "write LAS and CityJSON z as heights above the ground even "
                   "where a DTM or LiDAR gives the ground's altitude (PLY z is always above the ground)",
                   action="store_true")


def known_heights():
    return setting(None, "--known-heights", "a JSON object of the buildings whose heights are known, by id: "
                   "{\"ID\": {\"eave_height\": M, \"top_height\": M}} (either may be absent); they are the "
                   "user's heights for those buildings, and calibrate the sun and their neighbours' heights",
                   metavar="FILE")


def check_surface_model(settings) -> None:
    """One surface model: an nDSM, a DSM with its DTM, or a LiDAR cloud (SettingError otherwise)."""
    if (settings.dsm is None) != (settings.dtm is None):
        missing, given = ("dsm", "--dtm") if settings.dsm is None else ("dtm", "--dsm")
        raise SettingError(missing, f"is needed with {given}: give both --dsm and --dtm (or an nDSM with --ndsm)")
    given = [name for name in ("ndsm", "dsm", "lidar") if getattr(settings, name) is not None]
    if len(given) > 1:
        raise SettingError(given[1], f"and --{given[0]} both give a surface model: give one of them")


def torchrun_environment() -> tuple[int, int]:
    """(rank, world size) as torchrun sets them (RANK, WORLD_SIZE; (0, 1) without), checked with what joining
    its process group needs (MASTER_ADDR, MASTER_PORT), so that a hand-set environment is one line, not
    torch's traceback at the group's start."""
    import os

    def whole(name: str, default: str, low: int) -> int:
        text = os.environ.get(name, default)
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < low:
            raise EngineError(f"{name}={text!r} must be a whole number, at least {low}: run under torchrun, which "
                              f"sets it, or unset it")
        return value

    world, rank = whole("WORLD_SIZE", "1", 1), whole("RANK", "0", 0)
    whole("LOCAL_RANK", "0", 0)
    if rank >= world:
        raise EngineError(f"RANK={rank} must be below WORLD_SIZE={world}: run under torchrun, which sets both, or "
                          f"unset them")
    missing = [name for name in ("MASTER_ADDR", "MASTER_PORT") if world > 1 and not os.environ.get(name)]
    if missing:
        raise EngineError(f"WORLD_SIZE={world} needs {' and '.join(missing)}, where its processes meet: run under "
                          f"torchrun, which sets them, or set them")
    return rank, world


class Checked:
    """Settings checked when made."""

    def __post_init__(self):
        check_fields(self)


@dataclass
class UserHeights(Checked):
    """Settings with the user's eave_height, ridge_height and storeys: consistent with each other."""

    eave_height: float | None = eave_height()
    ridge_height: float | None = ridge_height()
    storeys: float | None = storeys()

    def __post_init__(self):
        super().__post_init__()
        if self.eave_height is not None and self.ridge_height is not None and self.ridge_height < self.eave_height:
            raise SettingError("ridge_height", f"{self.ridge_height:g} m is below the eave height "
                                               f"{self.eave_height:g} m: give a ridge height at or above the eave's")


@dataclass
class ImageHeights(UserHeights):
    """Settings with the heights rule and the sun: consistent with each other."""

    heights: str | None = heights_rule()
    height_correction: str = height_correction()
    sun_azimuth: float | None = sun_azimuth()
    sun_elevation: float | None = sun_elevation()
    sun_time: str | None = sun_time()
    sun_date: str | None = sun_date()
    latitude: float | None = latitude()
    longitude: float | None = longitude()

    def __post_init__(self):
        super().__post_init__()
        if self.sun_time is not None and self.sun_elevation is not None:
            raise SettingError("sun_time", "and --sun-elevation both give the sun's elevation: give one of them")
        if (self.latitude is None) != (self.longitude is None):
            raise SettingError("latitude" if self.latitude is None else "longitude",
                               "is needed with the other: give both --latitude and --longitude")
        if self.sun_date is not None and self.sun_time is not None:
            raise SettingError("sun_date", "and --sun-time both say when the image was taken: give one of them "
                                           "(--sun-date where only the day is known)")
        if self.latitude is not None and self.sun_time is None and self.sun_date is None:
            raise SettingError("latitude", "is only used with --sun-time or --sun-date: give when the image was "
                                           "taken")


def implausible_gsd(gsd: float | None) -> list[str]:
    """A warning for a GSD outside PLAUSIBLE_GSD (used all the same)."""
    low, high = PLAUSIBLE_GSD
    return [] if gsd is None or low <= gsd <= high else [
        f"a ground sampling distance of {gsd:g} m per pixel is outside the plausible {low:g}..{high:g} m"]


def check_gsd(gsd: float | None, forced: bool) -> None:
    """A GSD (metres per pixel) in GSD_RANGE, or with ``forced`` in FORCED_GSD_RANGE; else SettingError."""
    low, high = FORCED_GSD_RANGE if forced else GSD_RANGE
    if gsd is not None and not low <= gsd <= high:
        fix = ("" if forced else " (or add --force-gsd to allow "
               f"{FORCED_GSD_RANGE[0]:g}..{FORCED_GSD_RANGE[1]:g})")
        raise SettingError("gsd", f"{gsd:g} m per pixel is outside {low:g}..{high:g}: give the image's ground "
                                  f"sampling distance in metres per pixel{fix}")


@dataclass
class ReconstructSettings(ImageHeights):
    """``engine.pipeline.reconstruct``'s options."""

    points: int = setting(10000, "--points", check=in_range(MIN_POINTS, MAX_POINTS), type=int)
    sampler: str | None = setting(None, "--sampler", "default: the checkpoint's", one_of(SAMPLERS), choices=SAMPLERS)
    steps: int | None = setting(None, "--steps", "DDIM steps (default: the checkpoint's)", at_least(0), type=int)
    seed: int = setting(0, "--seed", check=in_range(0, MAX_SEED), type=int)
    device: str = setting("cpu", "--device", check=one_of(DEVICES), choices=DEVICES)
    roof: str = setting("network", "--roof", "where the start's roof comes from: read from the image (default) or "
                        "the mask's hip rule", one_of(ROOF_SOURCES), choices=ROOF_SOURCES)
    gsd: float | None = setting(None, "--gsd", "ground sampling distance in metres per pixel: output in metres "
                                f"({GSD_RANGE[0]:g}..{GSD_RANGE[1]:g} unless --force-gsd)", positive, type=float)
    force_gsd: bool = setting(False, "--force-gsd", f"allow a --gsd outside {GSD_RANGE[0]:g}..{GSD_RANGE[1]:g} (down "
                              f"to {FORCED_GSD_RANGE[0]:g}, up to {FORCED_GSD_RANGE[1]:g})", action="store_true")

    def __post_init__(self):
        super().__post_init__()
        check_gsd(self.gsd, self.force_gsd)
        if self.gsd is None and any(value is not None for value in (self.eave_height, self.ridge_height,
                                                                    self.storeys)):
            raise SettingError("gsd", "is needed for heights in metres: give the image's ground sampling "
                                      "distance (metres per pixel) or a georeferenced image")


MESH_FORMATS = ("glb", "obj", "ply")  # batch --mesh-formats


def mesh_formats_check(value):
    names = [name.strip().lower() for name in str(value).split(",")]
    unknown = [name for name in names if name not in MESH_FORMATS]
    return f"{value!r} names {', '.join(map(repr, unknown))}: use any of {', '.join(MESH_FORMATS)}" if unknown \
        else None


@dataclass
class BatchSettings(ImageHeights):
    """What a batch building's result depends on (``engine.batch.Settings``); resume redoes a building whose
    record has other settings, so these fields are its records' ``settings``."""

    points: int = setting(10000, "--points", check=in_range(MIN_POINTS, MAX_POINTS), type=int)
    seed: int = setting(0, "--seed", check=in_range(0, MAX_SEED), type=int)
    checkpoint: str | None = setting(None, "--checkpoint", "a model checkpoint (default: the bundled model)")
    pipeline: str | None = setting(None, "--pipeline", "a pipeline folder (default: the shipped one, "
                                   "engine/models/aim2pc/)", metavar="FOLDER")
    margin: float | None = setting(  # None: MARGIN_SHARE of its larger side; %%: argparse %-formats help
        None, "--margin", f"pixels around each footprint (default: {MARGIN_SHARE * 100:.0f}%% of its larger side)",
        at_least(0), type=float, metavar="PX")
    fields: dict = field(default_factory=dict)  # the footprint properties to read heights from (the --*-field flags)
    view_azimuth: float | None = view_azimuth()  # the lean of an off-nadir orthophoto (engine.heights.lean)
    view_off_nadir: float | None = view_off_nadir()
    batch_size: int = setting(BATCH_SIZE, "--batch-size", "buildings per network call", at_least(1), type=int)
    mesh: bool = setting(False, "--mesh", "also write each building's LoD2 solid (buildings/ID.glb) and the "
                         "block's (block.glb)", action="store_true")
    mesh_formats: str = setting("glb", "--mesh-formats", "with --mesh, the solids' files: any of glb, obj (with its "
                                ".mtl), ply (ID.solid.ply: ID.ply is the cloud), comma-separated",
                                mesh_formats_check, metavar="LIST")
    cityjson: bool = setting(False, "--cityjson", "also write each building's LoD 1.2 and LoD2 solids as CityJSON "
                             "2.0 in the image's CRS (buildings/ID.city.json) and the block's (block.city.json, "
                             "and as CityJSONSeq: block.city.jsonl)", action="store_true")
    skip_edge: bool = setting(False, "--skip-edge", "leave out the footprints the image's edge cuts (default: "
                              "reconstruct the part inside, with a warning)", action="store_true")
    ndsm: str | None = ndsm()
    dsm: str | None = dsm()
    dtm: str | None = dtm()
    lidar: str | None = lidar()
    # the surface model's files as run_batch found them (engine.heights.surface.file_identity): resume redoes a
    # building whose model changed
    surface_identity: dict = field(default_factory=dict)
    heights_above_ground: bool = heights_above_ground()
    known_heights: str | None = known_heights()
    # the --known-heights file as run_batch found it (engine.heights.surface.file_identity): resume redoes a
    # building whose known heights may have changed
    known_heights_identity: dict = field(default_factory=dict)

    def __post_init__(self):
        super().__post_init__()
        check_surface_model(self)
        if self.mesh_formats != "glb" and not self.mesh:
            raise SettingError("mesh_formats", f"{self.mesh_formats!r} is for the solids: give --mesh with it")

    @property
    def mesh_suffixes(self) -> tuple:
        """The solids' formats asked for, in the order given, each once."""
        return tuple(dict.fromkeys(name.strip().lower() for name in self.mesh_formats.split(",")))


# A batch worker's resident memory: its pipeline and height correction loaded, reconstructing (issue 39's measure,
# about 320 MB each); the orthophoto's pixels are shared between workers (engine.batch.runner), not counted here.
WORKER_MEMORY = 320 * 2**20


def machine_memory() -> int | None:
    """This machine's physical memory in bytes (os.sysconf), None where the system does not tell it."""
    import os

    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # Windows has no sysconf
        return None


def most_workers() -> int | None:
    """The most batch workers this machine's memory holds (physical memory // WORKER_MEMORY, at least 1), None
    where its memory is not known."""
    memory = machine_memory()
    return None if memory is None else max(1, memory // WORKER_MEMORY)


def workers_check(value):
    """At least 1, and no more than this machine's memory holds: past it the system swaps or kills workers."""
    bound = most_workers()
    return at_least(1)(value) or (None if value is None or bound is None or value <= bound else
                                  f"must be at most {bound} on this machine ({machine_memory() / 2**30:.0f} GiB of "
                                  f"memory, about {WORKER_MEMORY // 2**20} MB a worker), not {value}: give fewer")


@dataclass
class BatchRun(Checked):
    """How ``engine.batch.run_batch`` runs, beside what its buildings depend on (``BatchSettings``)."""

    limit: int | None = setting(None, "--limit", "the first K footprints only", at_least(1), type=int)
    workers: int | None = setting(None, "--workers", "worker processes (default: all cores; at most one per "
                                  f"{WORKER_MEMORY // 2**20} MB of the machine's memory)", workers_check, type=int)
    device: str = setting("cpu", "--device", check=one_of(DEVICES), choices=DEVICES)
    force_gsd: bool = setting(False, "--force-gsd", f"allow an orthophoto whose pixel size is outside "
                              f"{GSD_RANGE[0]:g}..{GSD_RANGE[1]:g} m", action="store_true")


@dataclass
class PrepareSettings(Checked):
    """``engine.data.prepare.prepare_dataset``'s options."""

    points: int = setting(PREPARED_POINTS, "--points", "ground-truth points per building (10000)",
                          in_range(1, MAX_POINTS), type=int)
    size: int = setting(IMAGE_SIZE, "--size", f"stored image size in pixels ({IMAGE_SIZE})", in_range(8, 4096),
                        type=int)
    workers: int | None = setting(None, "--workers", "worker processes (default: all CPU cores)", at_least(1),
                                  type=int)
    limit: int | None = setting(None, "--limit", "prepare only the first K buildings by name", at_least(1), type=int)
    strict: bool = setting(False, "--strict", "exit non-zero when any building is skipped", action="store_true")


@dataclass
class EvaluateSettings(Checked):
    """``engine.training.evaluate.evaluate``'s options (``evaluate_pipeline`` takes those after ``limit``)."""

    split: str = setting("val", "--split", check=one_of(SPLITS), choices=SPLITS)
    limit: int | None = setting(None, "--limit", check=at_least(1), type=int)
    points: int = setting(10000, "--points", check=in_range(MIN_POINTS, MAX_POINTS), type=int)
    sampler: str | None = setting(None, "--sampler", check=one_of(SAMPLERS), choices=SAMPLERS)
    steps: int | None = setting(None, "--steps", check=at_least(0), type=int)
    seed: int = setting(0, "--seed", check=in_range(0, MAX_SEED), type=int)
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
