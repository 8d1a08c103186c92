"""Files written atomically (one at a time, or several staged to be written together or not at all), output
folders checked before work, files' checksums, and point clouds as PLY (plyfile)."""
from __future__ import annotations

import hashlib
import os
import shutil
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



STAGING_PREFIX = ".staging"  # a run's files before they replace its outputs (a folder beside them)


def shown(path: Path) -> Path:
    """The output a temporary or staged file stands for (the name a user gave), for messages."""
    path = Path(path)
    if path.parent.name.startswith(STAGING_PREFIX):
        return path.parent.parent / path.name
    return path


def write_error(path, error: OSError) -> EngineError:
    """An OSError on output as one line naming the output (read-only, not a folder, disk full...)."""
    return EngineError(f"cannot write {shown(path)}: {error.strerror or error} (check the folder exists, is "
                       f"writable and has room)")


@contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path`` (same folder, so os.replace is atomic); move it into place
    only if the block succeeds, and remove it otherwise. An OSError becomes one EngineError line."""
    path = Path(path)
    temporary = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
        os.close(handle)
        os.chmod(temporary, FILE_MODE)
        yield Path(temporary)
        os.replace(temporary, path)
    except OSError as error:
        raise write_error(path, error) from None
    finally:
        if temporary is not None and os.path.exists(temporary):
            os.unlink(temporary)


def move_files(source: Path, folder: Path, last=()) -> None:
    """Move every file of ``source`` (not its folders) into ``folder``, those named in ``last`` last and in
    that order; each move is an os.replace (same filesystem: atomic), so every file is old or new, never
    half of either."""
    names = [path.name for path in sorted(source.iterdir()) if path.is_file() and path.name not in last]
    for name in names + [name for name in last if (source / name).is_file()]:
        move_file(source / name, folder / name)


def move_file(source: Path, target: Path) -> None:
    """os.replace (atomic on one filesystem), an OSError as one line naming the target."""
    try:
        os.replace(source, target)
    except OSError as error:
        raise write_error(target, error) from None


@contextmanager
def staged(*paths):
    """Yield, for each output path, where to write it instead: in a staging folder beside it (same
    filesystem). When the block succeeds every file written there (with companions such as an OBJ's .mtl)
    replaces its output; the staging folders go either way. So the outputs are all written or none is."""
    paths = [Path(path) for path in paths]
    stages: dict[Path, Path] = {}
    try:
        for path in paths:
            if path.parent not in stages:
                try:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    stages[path.parent] = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX + "-", dir=path.parent))
                except OSError as error:
                    raise write_error(path, error) from None
        yield [stages[path.parent] / path.name for path in paths]
        for folder, stage in stages.items():
            move_files(stage, folder, last=[path.name for path in paths if path.parent == folder])
    finally:
        for stage in stages.values():
            shutil.rmtree(stage, ignore_errors=True)


def check_output_folder(folder, name: str | None = None) -> None:
    """Refuse, in one line, a folder that cannot be written (read-only, a file in the way, a read-only
    filesystem) before any work: a temporary file is made and removed in it or, if it does not exist yet,
    in the nearest folder above it that does; nothing is left behind. ``name``: what the line calls it."""
    folder = Path(folder).absolute()
    name = name or f"the output folder {folder}"
    existing = folder
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise EngineError(f"cannot write {name}: {existing} is a file, not a folder")
    try:
        handle, probe = tempfile.mkstemp(prefix=".write-check-", dir=existing)
        os.close(handle)
        os.unlink(probe)
    except OSError as error:
        raise EngineError(f"cannot write {name}: {error.strerror or error} in {existing}") from None


def refuse_inputs_as_output(output, inputs: dict, flag: str, folder: bool = False) -> None:
    """One line, before any work, for an output that is one of ``inputs`` (what each is called -> its path,
    or None) or, with ``folder`` (an output folder, whose files a run replaces and removes), that holds one."""
    target = Path(output).resolve()
    for name, path in inputs.items():
        if path is None:
            continue
        source = Path(path).resolve()
        if source == target or folder and target in source.parents:
            raise EngineError(f"{flag} {output} {'is' if source == target else 'holds'} the {name} {path}: a run "
                              f"never writes over its inputs; give {flag} a {'folder' if folder else 'file'} "
                              f"elsewhere")


def check_output_file(path, name: str = "the output") -> None:
    """check_output_folder for a file's folder; a folder where the file should be is refused too."""
    path = Path(path)
    if path.is_dir():
        raise EngineError(f"cannot write {name} {path}: it is a folder; name the file to write")
    check_output_folder(path.parent, f"{name} {path}")


def file_facts(path) -> dict:
    """A file's size and sha256, which a record keeps so that a changed or truncated file is noticed."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return {"bytes": os.path.getsize(path), "sha256": digest.hexdigest()}


def matches(path, facts: dict) -> bool:
    """Whether a file is still the one whose file_facts are ``facts``."""
    path = Path(path)
    return path.is_file() and path.stat().st_size == facts.get("bytes") and file_facts(path) == facts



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
