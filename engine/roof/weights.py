"""Roof-network checkpoints: data, never code (a dict of tensors and plain values, weights_only loading)."""
from __future__ import annotations

from pathlib import Path

from ..errors import EngineError
from ..io import read_weights, write_weights
from .unet import RoofNet, RoofNetConfig

ROOFNET_FORMAT = "aim2pc-roofnet"
DEFAULT_ROOFNET = Path(__file__).resolve().parents[1] / "models" / "roofnet_default.pt"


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
