"""Files written atomically, and point clouds as PLY (plyfile)."""
from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElement

from ..errors import EngineError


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
