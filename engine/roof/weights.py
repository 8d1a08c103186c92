"""Roof-network checkpoints: data, never code (a dict of tensors and plain values, weights_only loading)."""
from __future__ import annotations

from pathlib import Path

import torch

from ..errors import EngineError
from ..io import atomic_path
from .unet import RoofNet, RoofNetConfig

ROOFNET_FORMAT = "aim2pc-roofnet"
DEFAULT_ROOFNET = Path(__file__).resolve().parents[1] / "models" / "roofnet_default.pt"


def save_roofnet(path, model: RoofNet, extra: dict | None = None) -> None:
    payload = {"format": ROOFNET_FORMAT, "version": 1, "config": model.config.to_dict(),
               "model": {key: value.detach().cpu() for key, value in model.state_dict().items()},
               "extra": extra or {}}
    with atomic_path(path) as temporary:
        torch.save(payload, temporary)


def load_roofnet(path=None, device="cpu") -> RoofNet:
    """The roof network of a checkpoint (the bundled one when ``path`` is None), in eval mode."""
    path = DEFAULT_ROOFNET if path is None else Path(path)
    if not path.is_file():
        raise EngineError(f"roof network not found: {path} (train one with `python -m engine train-roof` or "
                          f"omit it for the bundled one)")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:
        raise EngineError(f"roof network {path} is corrupt or not a checkpoint ({type(error).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != ROOFNET_FORMAT:
        raise EngineError(f"{path} is not a roof-network checkpoint (no '{ROOFNET_FORMAT}' header)")
    model = RoofNet(RoofNetConfig.from_dict(payload["config"]))
    try:
        model.load_state_dict(payload["model"])
    except RuntimeError as error:
        raise EngineError(f"roof network {path} does not fit its configuration "
                          f"({str(error).strip().splitlines()[0]}): re-train it") from None
    return model.to(device).eval()
