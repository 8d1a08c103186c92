"""The torch device a user asks for, checked once."""
from __future__ import annotations

import torch

from ..errors import EngineError


def resolve_device(device: str) -> torch.device:
    if device == "cuda" and not torch.cuda.is_available():
        raise EngineError("device 'cuda' was asked for but torch sees no CUDA GPU: use --device cpu")
    if device not in ("cpu", "cuda"):
        raise EngineError(f"unknown device {device!r}: use cpu or cuda")
    return torch.device(device)
