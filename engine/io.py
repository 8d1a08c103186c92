"""Point clouds as PLY (plyfile) and checkpoints, each written atomically.

A checkpoint is data, never code: it is a dict of tensors and plain values,
loaded with ``torch.load(..., weights_only=True)``, and it carries its model
configuration so loading needs no flags.
"""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import torch
from plyfile import PlyData, PlyElement

from .config import ModelConfig
from .errors import EngineError

CHECKPOINT_FORMAT = "aim2pc-checkpoint"
DEFAULT_CHECKPOINT = Path(__file__).resolve().parent / "models" / "aim2pc_default.pt"


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current


FILE_MODE = 0o666 & ~_umask()  # what an ordinary open() would give, not mkstemp's 0600


@contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path`` (same folder, so os.replace is atomic); move it into place
    only if the block succeeds, and remove it otherwise."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    os.close(handle)
    os.chmod(temporary, FILE_MODE)
    try:
        yield Path(temporary)
        os.replace(temporary, path)
    finally:
        if os.path.exists(temporary):
            os.unlink(temporary)


def write_ply(path, points: np.ndarray, attributes: dict | None = None, comments=()) -> None:
    """Binary PLY with float x, y, z, one property per extra attribute (N,; float unless integer) and
    header comments (units, CRS, heights: one line each)."""
    points = np.asarray(points, dtype=np.float32)
    attributes = {name: np.asarray(values) for name, values in (attributes or {}).items()}
    columns = [("x", "f4"), ("y", "f4"), ("z", "f4")] + [
        (name, "i4" if np.issubdtype(values.dtype, np.integer) else "f4") for name, values in attributes.items()]
    vertices = np.empty(len(points), dtype=columns)
    vertices["x"], vertices["y"], vertices["z"] = points[:, 0], points[:, 1], points[:, 2]
    for name, values in attributes.items():
        vertices[name] = values
    with atomic_path(path) as temporary:
        PlyData([PlyElement.describe(vertices, "vertex")], text=False,
                comments=[" ".join(str(line).split()) for line in comments]).write(str(temporary))


def read_ply(path):
    """Points (N, 3) and a dict of the other vertex properties."""
    try:
        vertex = PlyData.read(str(path))["vertex"].data
    except Exception as error:
        raise EngineError(f"cannot read point cloud {path}: {error}") from None
    points = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1).astype(np.float32)
    extra = {name: np.asarray(vertex[name]) for name in vertex.dtype.names if name not in ("x", "y", "z")}
    return points, extra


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
    from .model import build_model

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
