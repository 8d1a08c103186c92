"""Checkpoints of the refinement model and of the roof network, each written atomically, and the pipeline
folder that ships them with the scheduler settings and the height correction.

A checkpoint is data, never code: it is a dict of tensors and plain values,
loaded with ``torch.load(..., weights_only=True)``, and it carries its model
configuration so loading needs no flags.

A pipeline folder (``engine.pipeline.ReconstructionPipeline.save_pretrained`` writes one, ``from_pretrained``
loads it) holds one file per component of :data:`COMPONENTS` and an index, ``model_index.json``, that names
each: its file, the file's sha256 and its model card (a short Markdown file beside it). The shipped pipeline
is the folder :data:`SHIPPED` (``engine/models/aim2pc/``); ``DEFAULT_CHECKPOINT`` and ``DEFAULT_ROOFNET``
are its refinement's and roof network's files as its index names them, and ``load_model`` and
``load_roofnet`` without a path load them with their hash checked. No model is held here.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..core.files import FILE_MODE, atomic_path, file_facts, write_error
from ..errors import EngineError
from .config import ModelConfig

if TYPE_CHECKING:  # torch is imported where weights are read or written: the index alone needs none
    import torch

    from .roofnet import RoofNet

MODELS = Path(__file__).resolve().parents[1] / "models"  # the shipped pipeline folders (engine/models/)
SHIPPED = MODELS / "aim2pc"  # the shipped pipeline
INDEX = "model_index.json"
PIPELINE_FORMAT = "aim2pc-pipeline"
SCHEDULER_FORMAT = "aim2pc-scheduler"
CHECKPOINT_FORMAT = "aim2pc-checkpoint"
ROOFNET_FORMAT = "aim2pc-roofnet"
# A pipeline's components, in the index's order, with what messages call them.
COMPONENTS = {"roofnet": "the roof network", "refinement": "the refinement", "scheduler": "the scheduler settings",
              "height_correction": "the height correction"}
# The files save_pretrained writes for them (a folder's own index may name others).
FILES = {"roofnet": "roofnet_default.pt", "refinement": "aim2pc_default.pt", "scheduler": "scheduler.json",
         "height_correction": "height_correction.pt"}
CARDS = {name: f"{name}.md" for name in COMPONENTS}
SHA256 = re.compile(r"[0-9a-f]{64}")


def __getattr__(name: str) -> Path:
    """``DEFAULT_CHECKPOINT`` and ``DEFAULT_ROOFNET``: the shipped refinement's and roof network's files, read
    from the shipped folder's index when asked for (a path, not a model; its hash is checked where it loads)."""
    component = {"DEFAULT_CHECKPOINT": "refinement", "DEFAULT_ROOFNET": "roofnet"}.get(name)
    if component is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return read_index().file(component)


def folder_fix(folder: Path) -> str:
    """How to mend a damaged pipeline folder, for messages."""
    if Path(folder).resolve() == SHIPPED:
        return (f"restore the shipped folder (`git checkout -- engine/models/{SHIPPED.name}` in a checkout, or "
                f"reinstall the extension)")
    return "restore the folder, or write it again with ReconstructionPipeline.save_pretrained"


@dataclass(frozen=True)
class PipelineIndex:
    """A pipeline folder's index, read and checked: component name -> its entry (file, sha256, card)."""

    folder: Path
    entries: dict

    @property
    def path(self) -> Path:
        return self.folder / INDEX

    def file(self, name: str) -> Path:
        return self.folder / self.entries[name]["file"]

    def card(self, name: str) -> Path:
        return self.folder / self.entries[name]["card"]

    def card_text(self, name: str) -> str | None:
        """The component's model card, None where the folder lacks it (a card is documentation: nothing loads it)."""
        try:
            return self.card(name).read_text(encoding="utf-8")
        except OSError:
            return None

    def verified(self, name: str) -> Path:
        """The component's file, refused in one line when it is missing or its sha256 is not the index's."""
        path, what = self.file(name), COMPONENTS[name]
        if not path.is_file():
            raise EngineError(f"{path} is missing: the pipeline's {self.path} names it as {what}; "
                              f"{folder_fix(self.folder)}")
        found, expected = file_facts(path)["sha256"], self.entries[name]["sha256"]
        if found != expected:
            raise EngineError(f"{path} ({what}) does not match the sha256 in {self.path} (the file's is "
                              f"{found[:12]}..., the index's {expected[:12]}...): it was changed or damaged; "
                              f"{folder_fix(self.folder)}")
        return path


def read_index(folder=None) -> PipelineIndex:
    """The index of the pipeline folder ``folder`` (None: the shipped one), or one EngineError naming the file
    and the fix: no folder, no index, an index that is not JSON, or one without every component of
    :data:`COMPONENTS` as a file, a sha256 and a card in the folder."""
    folder = SHIPPED if folder is None else Path(folder)
    path = folder / INDEX
    if not folder.is_dir():
        raise EngineError(f"pipeline folder not found: {folder} (give a folder that "
                          f"ReconstructionPipeline.save_pretrained wrote, or none for the shipped one)")
    if not path.is_file():
        raise EngineError(f"{folder} is not a pipeline folder: it has no {INDEX} (give a folder that "
                          f"ReconstructionPipeline.save_pretrained wrote; {folder_fix(folder)})")

    def malformed(problem: str) -> EngineError:
        return EngineError(f"{path} is not a pipeline index: {problem}; {folder_fix(folder)}")

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as error:
        raise malformed(f"it cannot be read ({error})") from None
    except json.JSONDecodeError as error:
        raise malformed(f"not JSON ({error.msg} at line {error.lineno})") from None
    if not isinstance(data, dict) or data.get("format") != PIPELINE_FORMAT:
        raise malformed(f"no '{PIPELINE_FORMAT}' format")
    if data.get("version") != 1:
        raise malformed(f"version {data.get('version')!r}, where this engine reads version 1")
    components = data.get("components")
    if not isinstance(components, dict):
        raise malformed("no components")
    entries = {}
    for name in COMPONENTS:
        entry = components.get(name)
        if not isinstance(entry, dict):
            raise malformed(f"it names no {name} ({COMPONENTS[name]})")
        for key in ("file", "card"):
            value = entry.get(key)
            if not isinstance(value, str) or not value or Path(value).name != value or value in (".", ".."):
                raise malformed(f"the {name}'s {key} must be a file name in the folder, not {value!r}")
        if not isinstance(entry.get("sha256"), str) or not SHA256.fullmatch(entry["sha256"]):
            raise malformed(f"the {name}'s sha256 must be 64 lowercase hex digits, not {entry.get('sha256')!r}")
        entries[name] = {key: entry[key] for key in ("file", "sha256", "card")}
    return PipelineIndex(folder, entries)


def write_index(folder, entries: dict) -> None:
    """``folder``'s index for component entries (name -> file, card; the sha256 of each file is taken here)."""
    folder = Path(folder)
    components = {name: {"file": entries[name]["file"], "sha256": file_facts(folder / entries[name]["file"])["sha256"],
                         "card": entries[name]["card"]} for name in COMPONENTS}
    text = json.dumps({"format": PIPELINE_FORMAT, "version": 1, "components": components}, indent=2) + "\n"
    with atomic_path(folder / INDEX) as temporary:
        temporary.write_text(text, encoding="utf-8")


def record_file(path) -> str | None:
    """After a component's file was replaced in place (a promoted checkpoint, a retrained correction): its new
    sha256 written into the index beside it, so the folder loads again. Returns the component's name, or
    None where no index beside it names the file (then nothing is written)."""
    path = Path(path)
    try:
        index = read_index(path.parent)
    except EngineError:
        return None
    for name, entry in index.entries.items():
        if entry["file"] == path.name:
            write_index(index.folder, index.entries)
            return name
    return None


@contextmanager
def atomic_folder(folder):
    """Yield a temporary folder beside ``folder`` to write a pipeline into; when the block succeeds it takes
    ``folder``'s place by a rename (an existing pipeline folder, or an empty folder, is replaced; anything
    else there is refused), and it is removed otherwise. An OSError becomes one EngineError line."""
    folder = Path(folder)
    if folder.exists() and not (folder.is_dir() and ((folder / INDEX).is_file() or not any(folder.iterdir()))):
        what = "a file" if not folder.is_dir() else f"a folder with files and no {INDEX}"
        raise EngineError(f"cannot save the pipeline to {folder}: it is {what}; name a new folder or a pipeline "
                          f"folder to replace")
    temporary = old = None
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        temporary = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=".part", dir=folder.parent))
        os.chmod(temporary, FILE_MODE | (FILE_MODE & 0o444) >> 2)  # a folder's usual mode, not mkdtemp's 0700
        yield temporary
        if folder.exists():
            old = temporary.with_suffix(".old")
            os.replace(folder, old)
        os.replace(temporary, folder)
    except OSError as error:
        raise write_error(folder, error) from None
    finally:
        for leftover in (temporary, old):
            if leftover is not None and leftover.exists():
                shutil.rmtree(leftover, ignore_errors=True)


@dataclass(frozen=True)
class SchedulerSettings:
    """The pipeline's sampler and its number of reverse steps (ddim's; ddpm takes every timestep from the
    start), what a call takes unless told otherwise."""

    sampler: str
    steps: int

    @classmethod
    def of_config(cls, config: ModelConfig) -> "SchedulerSettings":
        """What a refinement's configuration samples with (a checkpoint given on its own brings these)."""
        return cls(config.sampler, int(config.sampler_steps))

    def to_dict(self) -> dict:
        return {"format": SCHEDULER_FORMAT, "sampler": self.sampler, "steps": self.steps}


def read_scheduler(path) -> SchedulerSettings:
    """A pipeline folder's scheduler settings (JSON), or one EngineError naming the file."""
    from ..settings import SAMPLERS

    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise EngineError(f"cannot read the scheduler settings {path} ({error}); {folder_fix(path.parent)}") from None
    if not isinstance(data, dict) or data.get("format") != SCHEDULER_FORMAT:
        raise EngineError(f"{path} is not scheduler settings (no '{SCHEDULER_FORMAT}' format); "
                          f"{folder_fix(path.parent)}")
    sampler, steps = data.get("sampler"), data.get("steps")
    if sampler not in SAMPLERS or not isinstance(steps, int) or isinstance(steps, bool) or steps < 0:
        raise EngineError(f"{path}: the sampler must be one of {', '.join(SAMPLERS)} and the steps a count of 0 "
                          f"or more, not {sampler!r} and {steps!r}; {folder_fix(path.parent)}")
    return SchedulerSettings(sampler, steps)


def write_scheduler(path, settings: SchedulerSettings) -> None:
    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(settings.to_dict(), indent=2) + "\n", encoding="utf-8")


def shipped(name: str) -> Path:
    """The shipped pipeline's file of component ``name``, its sha256 checked against the index."""
    return read_index().verified(name)


def write_weights(path, file_format: str, model: torch.nn.Module, config: dict, extra: dict | None = None) -> None:
    """A model's weights, its configuration and ``extra`` as a checkpoint of ``file_format``, atomically."""
    import torch

    payload = {"format": file_format, "version": 1, "config": config,
               "model": {key: value.detach().cpu() for key, value in model.state_dict().items()},
               "extra": extra or {}}
    with atomic_path(path) as temporary:
        torch.save(payload, temporary)



def read_weights(path, file_format: str, what: str, kind: str, missing_fix: str, corrupt_fix: str = "") -> dict:
    """The raw checkpoint dict of ``file_format``, or one clear EngineError naming the file.

    ``what`` names the file in messages ("checkpoint"), ``kind`` what it must be ("an AIM2PC checkpoint").
    """
    import torch

    path = Path(path)
    if not path.is_file():
        raise EngineError(f"{what} not found: {path} ({missing_fix})")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise EngineError(f"{what} {path} is corrupt or not a checkpoint ({type(error).__name__}){corrupt_fix}") \
            from None
    if not isinstance(payload, dict) or payload.get("format") != file_format:
        raise EngineError(f"{path} is not {kind} (no '{file_format}' header)")
    return payload



def save_checkpoint(path, model: torch.nn.Module, config: ModelConfig, extra: dict | None = None) -> None:
    write_weights(path, CHECKPOINT_FORMAT, model, config.to_dict(), extra)



def read_checkpoint(path) -> dict:
    """The raw checkpoint dict, or one clear EngineError naming the file."""
    return read_weights(path, CHECKPOINT_FORMAT, "checkpoint", "an AIM2PC checkpoint",
                        "train one with `python -m engine train` or omit it for the bundled default",
                        "; re-download or re-train it")



def load_model(path=None, device="cpu"):
    """The model of a checkpoint (the bundled default when ``path`` is None), in eval mode, and its payload."""
    from .denoiser import build_model

    path = shipped("refinement") if path is None else Path(path)
    payload = read_checkpoint(path)
    model = built_model(path, payload, "checkpoint", ModelConfig, build_model, lambda config, first: (
        f"checkpoint {path} does not fit the network of its configuration '{config.name}' ({first}); it was saved "
        f"by another version: re-train it"))
    return model.to(device).eval(), payload


def built_model(path, payload: dict, what: str, config_type, build, misfit):
    """The network a checkpoint's payload describes, its weights loaded: its configuration checked field by field
    (``config_type.from_dict``), then built (``build``); one EngineError naming the file where either fails
    (``misfit(config, first line of torch's error)`` says why the weights do not fit)."""
    try:
        config = config_type.from_dict(payload.get("config"))
    except EngineError as error:
        raise EngineError(f"{what} {path} has a configuration that cannot be built ({error}): re-train it or "
                          f"give another") from None
    model = build(config)
    try:
        model.load_state_dict(payload["model"])
    except RuntimeError as error:
        raise EngineError(misfit(config, str(error).strip().splitlines()[0])) from None
    return model


def save_roofnet(path, model: RoofNet, extra: dict | None = None) -> None:
    write_weights(path, ROOFNET_FORMAT, model, model.config.to_dict(), extra)



def load_roofnet(path=None, device="cpu") -> RoofNet:
    """The roof network of a checkpoint (the bundled one when ``path`` is None), in eval mode."""
    return read_roofnet(path, device)[0]


def read_roofnet(path=None, device="cpu"):
    """:func:`load_roofnet`'s network and its checkpoint's payload (what it says of its training in ``extra``)."""
    from .roofnet import RoofNet, RoofNetConfig

    path = shipped("roofnet") if path is None else Path(path)
    payload = read_weights(path, ROOFNET_FORMAT, "roof network", "a roof-network checkpoint",
                           "train one with `python -m engine train-roof` or omit it for the bundled one")
    model = built_model(path, payload, "roof network", RoofNetConfig, RoofNet, lambda config, first: (
        f"roof network {path} does not fit its configuration ({first}): re-train it"))
    return model.to(device).eval(), payload
