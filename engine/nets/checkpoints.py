"""Checkpoints of the refinement model and of the roof network, each written atomically.

A checkpoint is data, never code: it is a dict of tensors and plain values,
loaded with ``torch.load(..., weights_only=True)``, and it carries its model
configuration so loading needs no flags.
"""
from __future__ import annotations

from pathlib import Path

import torch

from ..core.files import atomic_path
from ..errors import EngineError
from .config import ModelConfig
from .roofnet import RoofNet, RoofNetConfig

MODELS = Path(__file__).resolve().parents[1] / "models"  # the bundled checkpoints
CHECKPOINT_FORMAT = "aim2pc-checkpoint"
DEFAULT_CHECKPOINT = MODELS / "aim2pc_default.pt"
ROOFNET_FORMAT = "aim2pc-roofnet"
DEFAULT_ROOFNET = MODELS / "roofnet_default.pt"


def write_weights(path, file_format: str, model: torch.nn.Module, config: dict, extra: dict | None = None) -> None:
    """A model's weights, its configuration and ``extra`` as a checkpoint of ``file_format``, atomically."""
    payload = {"format": file_format, "version": 1, "config": config,
               "model": {key: value.detach().cpu() for key, value in model.state_dict().items()},
               "extra": extra or {}}
    with atomic_path(path) as temporary:
        torch.save(payload, temporary)



def read_weights(path, file_format: str, what: str, kind: str, missing_fix: str, corrupt_fix: str = "") -> dict:
    """The raw checkpoint dict of ``file_format``, or one clear EngineError naming the file.

    ``what`` names the file in messages ("checkpoint"), ``kind`` what it must be ("an AIM2PC checkpoint").
    """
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

    path = DEFAULT_CHECKPOINT if path is None else Path(path)
    payload = read_checkpoint(path)
    config = ModelConfig.from_dict(payload["config"])
    model = build_model(config)
    try:
        model.load_state_dict(payload["model"])
    except RuntimeError as error:
        first = str(error).strip().splitlines()[0]
        raise EngineError(f"checkpoint {path} does not fit the network of its configuration "
                          f"'{config.name}' ({first}); it was saved by another version: re-train it") from None
    return model.to(device).eval(), payload


def save_roofnet(path, model: RoofNet, extra: dict | None = None) -> None:
    write_weights(path, ROOFNET_FORMAT, model, model.config.to_dict(), extra)



def load_roofnet(path=None, device="cpu") -> RoofNet:
    """The roof network of a checkpoint (the bundled one when ``path`` is None), in eval mode."""
    path = DEFAULT_ROOFNET if path is None else Path(path)
    payload = read_weights(path, ROOFNET_FORMAT, "roof network", "a roof-network checkpoint",
                           "train one with `python -m engine train-roof` or omit it for the bundled one")
    model = RoofNet(RoofNetConfig.from_dict(payload["config"]))
    try:
        model.load_state_dict(payload["model"])
    except RuntimeError as error:
        raise EngineError(f"roof network {path} does not fit its configuration "
                          f"({str(error).strip().splitlines()[0]}): re-train it") from None
    return model.to(device).eval()
