"""The torch device a user asks for, checked once."""
from __future__ import annotations

import torch

from ..settings import DEVICES, SettingError


def resolve_device(device: str) -> torch.device:
    if device == "cuda" and not torch.cuda.is_available():
        raise SettingError("device", "'cuda' was asked for but torch sees no CUDA GPU: use cpu")
    if device not in DEVICES:
        raise SettingError("device", f"{device!r} is unknown: use cpu or cuda")
    return torch.device(device)
