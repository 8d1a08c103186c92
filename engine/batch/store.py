"""A run's records on disk: each building's record, what resume reads back, the staging folder and the commit.

Stage, then commit: a run writes its buildings and block files into ``OUT/.staging`` and moves them into OUT
only at its end (the manifest last), removing the old files of its buildings it did not do; other buildings'
records in OUT stay unless pruned (``--prune``: those no longer in the footprints). A run that did no
building, or fewer than the earlier run in OUT because some failed, commits nothing (:func:`check_commit`).
A building's record is written after its files, with their sizes and sha256; resume takes a done record made
with the same settings in the same batch whose files still match it (:func:`resumed_entry`).
"""
from __future__ import annotations

import json
import os
import shutil
import socket
import time
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path, PurePosixPath

from ..core.files import FILE_MODE, atomic_path, matches, move_file, move_files
from ..errors import EngineError

MANIFEST_VERSION = 2  # 2: a building's record has its files' sizes and sha256 and its batch; older ones are redone
RUN_FIELDS = ("version", "settings", "batch")
OPTIONAL_BLOCK_FILES = ("block.glb", "block.obj", "block.mtl", "block.solid.ply", "block.city.json", "block.city.jsonl")  # what a building's record holds beyond its manifest entry


BUILDING_SUFFIXES = (".json", ".ply", ".solid.ply", ".solid.npz", ".glb", ".obj", ".mtl", ".city.json")  # ID + these: a building's files


def confined(root: Path, name) -> Path | None:
    """``root / name`` where ``name`` is a path a record of ours can hold: ``buildings/FILE``, relative, no
    ``..``, no link on the way; else None (a record naming anything else was not written by this project)."""
    if not isinstance(name, str) or "\\" in name:
        return None
    parts = PurePosixPath(name).parts
    if len(parts) != 2 or parts[0] != "buildings" or parts[1] in (".", "..") or "/".join(parts) != name:
        return None
    path = root
    for part in parts:
        path = path / part
        if path.is_symlink():
            return None
    return path


def record_paths_confined(root: Path, entry: dict) -> bool:
    """Whether a done record's ``files`` (a dict of file facts) and ``ply`` (one of them) are all :func:`confined`
    in ``root``."""
    files = entry.get("files")
    return isinstance(files, dict) and bool(files) and isinstance(entry.get("ply"), str) and entry["ply"] in files \
        and all(isinstance(facts, dict) and confined(root, name) is not None for name, facts in files.items())


def refuse_link(path: Path) -> None:
    """One line for a link where the run writes, moves or removes (it would reach outside OUT)."""
    if path.is_symlink():
        raise EngineError(f"{path} is a symbolic link: a run writes only inside its output folder; remove the link "
                          f"(or give another --out)")


def check_folders(out: Path, stage: Path, building_ids) -> None:
    """Refuse links in place of the folders a run writes in, and of the files of ``building_ids`` it may
    replace or remove, before any work."""
    for folder in (out / "buildings", stage, stage / "buildings"):
        refuse_link(folder)
    for folder in (out / "buildings", stage / "buildings"):
        if folder.is_dir():
            for path in building_files(folder, building_ids):
                refuse_link(path)


def building_files(folder: Path, building_ids) -> list[Path]:
    """The files in ``folder`` (OUT/buildings) that are a building's of ``building_ids``: its id and one of
    BUILDING_SUFFIXES. Nothing else there is ours to remove."""
    names = {f"{building_id}{suffix}" for building_id in building_ids for suffix in BUILDING_SUFFIXES}
    return [path for path in folder.iterdir() if path.name in names and (path.is_file() or path.is_symlink())]


def record_ids(folder: Path) -> list[str]:
    """The ids of the building records of ours in ``folder`` (OUT/buildings): ID.json holding our fields and id."""
    found = []
    for path in folder.glob("*.json"):
        if path.is_symlink() or not path.is_file():
            continue
        try:
            entry = json.loads(path.read_text())
        except (OSError, ValueError, RecursionError):
            continue
        if isinstance(entry, dict) and entry.get("id") == path.name[:-len(".json")] and "version" in entry:
            found.append(entry["id"])
    return found


LOCK_NAME = ".run.lock"  # in OUT while a run writes it: its pid, host and start


def running(pid) -> bool:
    """Whether a process of this host has the pid (one we may not signal is running)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


@contextmanager
def run_lock(out: Path):
    """Hold OUT for this run: a lock file naming this process, made exclusively, removed at the end. Another
    run's lock is refused with one line naming it; one whose process is gone from this host (a killed run) is
    taken over. Yields the note to report when it was (else None)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK_NAME
    refuse_link(path)
    mine = {"pid": os.getpid(), "host": socket.gethostname(),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    note = None
    try:
        handle = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, FILE_MODE)
    except FileExistsError:
        try:
            other = json.loads(path.read_text())
            pid, host, started = int(other["pid"]), str(other["host"]), str(other["started"])
        except (OSError, ValueError, TypeError, KeyError, RecursionError):
            raise EngineError(f"{path} is not a lock this project wrote: if no run is writing {out}, remove "
                              f"it") from None
        if host != mine["host"] or running(pid):
            raise EngineError(f"another run is writing {out} (pid {pid} on {host}, started {started}): wait for "
                              f"it, or give another --out; if it is gone, remove {path}")
        note = f"took over the lock of a run that stopped without finishing (pid {pid} on {host}, started {started})"
        handle = os.open(path, os.O_WRONLY | os.O_TRUNC)
    with os.fdopen(handle, "w") as written:
        json.dump(mine, written)
    try:
        yield note
    finally:
        path.unlink(missing_ok=True)


def record(building_id, status, reason=None, ply=None, centroid=None, heights=None, warnings=(),
           files: dict | None = None) -> dict:
    """A building's manifest entry; ``heights``: its ``engine.heights.rule.Heights`` where decided."""
    return {"id": building_id, "status": status, "reason": reason, "ply": ply,
            "centroid": list(centroid) if centroid is not None else None,
            "base_height": heights.base if heights else None,
            "eave_height": heights.eave if heights else None, "top_height": heights.ridge if heights else None,
            "height_source": heights.source if heights else None,
            "eave_sigma": heights.eave_sigma if heights else None, "top_sigma": heights.top_sigma if heights else None,
            "height_reason": heights.reason if heights else None,
            "height_cues": heights.cues if heights else None,
            "roof_shape": heights.roof_shape if heights else None,
            "base_altitude": heights.base_altitude if heights else None,  # the ground's, from a surface model
            "warnings": list(warnings), "files": files}


def write_json(path: Path, data) -> None:
    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(data, indent=1))


def write_record(root: Path, entry: dict, settings, plan: dict) -> dict:
    """A building's record (in OUT or its staging folder), written after its files; returns the entry."""
    write_json(root / f"buildings/{entry['id']}.json",
               {**entry, "version": MANIFEST_VERSION, "settings": asdict(settings), "batch": plan})
    return entry


def stored_entry(root: Path, building_id: str, settings, plan: dict) -> dict | None:
    """A building's record in ``root`` (OUT or its staging folder), without the run's fields, if it is of
    this version and was made with these settings in this batch; else None."""
    try:
        entry = json.loads((root / f"buildings/{building_id}.json").read_text())
    except (OSError, ValueError, RecursionError):
        return None
    if not isinstance(entry, dict) or entry.get("version") != MANIFEST_VERSION \
            or entry.get("settings") != asdict(settings) or entry.get("batch") != plan:
        return None
    for name in RUN_FIELDS:
        entry.pop(name)
    return entry


def resumed_entry(roots, building_id: str, settings, plan: dict):
    """(entry, root) of the first of ``roots`` holding a done record of the building (stored_entry) whose
    files are all :func:`confined` and still have the record's sizes and sha256; None if none does."""
    for root in roots:
        entry = stored_entry(root, building_id, settings, plan)
        if entry is not None and entry["status"] == "done" and record_paths_confined(root, entry) \
                and all(matches(root / name, facts) for name, facts in entry["files"].items()):
            return entry, root
    return None


def remove_leftovers(out: Path, stage: Path) -> None:
    """What a stopped run left: temporaries of files in writing, and staged block files (a run stopped during
    its commit); its staged buildings stay, for this run to resume."""
    for folder in (out / "buildings", stage / "buildings"):
        for leftover in folder.glob(".*.part"):
            leftover.unlink(missing_ok=True)
    for leftover in stage.glob("*"):
        if leftover.is_file():
            leftover.unlink()


def check_commit(out: Path, footprints, buildings: list[dict]) -> None:
    """Refuse a run that would replace OUT's block by an empty one or by one that lost buildings to errors
    (module docstring): one line, with the first failure (or skip) and what to do."""
    failed = [entry for entry in buildings if entry["status"] == "failed"]
    done = sum(entry["status"] == "done" for entry in buildings)
    first = (failed or [entry for entry in buildings if entry["status"] == "skipped"] or [None])[0]
    why = f" (first: {first['id']}: {first['reason']})" if first else ""
    if not done:
        raise EngineError(f"no building of {footprints} was reconstructed: {len(failed)} failed, "
                          f"{len(buildings) - len(failed)} skipped{why}; nothing written to {out}")
    try:
        earlier = int(json.loads((out / "manifest.json").read_text())["done"])
    except (OSError, ValueError, TypeError, KeyError):
        earlier = 0
    if failed and earlier > done:
        raise EngineError(f"kept the earlier run in {out} ({earlier} buildings done): this run did {done} and "
                          f"{len(failed)} failed{why}; fix that, or remove {out / 'manifest.json'} to write this "
                          f"run's block instead (a re-run resumes its buildings)")


def commit(out: Path, stage: Path, buildings: list[dict], roots: dict, pruned=()) -> None:
    """Put the staged run in place of OUT's: for each building done in this run, OUT's old record goes, its
    files move into OUT/buildings, then its record (so a record in OUT always matches its files); the other
    files of this run's buildings and every file of the ``pruned`` ones go (only those: :func:`building_files`;
    OUT's other buildings stay, a subset never prunes); then
    the block files move, the manifest last. Each move is atomic: a run stopped here leaves every file whole,
    and the next run completes it. Every file to be replaced is checked not to be a link before any moves."""
    kept, moves = set(), {}  # id -> (staged, target) of its files, its record last
    (out / "buildings").mkdir(parents=True, exist_ok=True)
    for entry in buildings:
        if entry["status"] == "done":
            root = roots[entry["id"]]
            if not record_paths_confined(root, entry):  # resumed_entry checked those it took; this run wrote the rest
                raise EngineError(f"the record of building {entry['id']} in {root} names files outside "
                                  f"{root / 'buildings'}: remove {root / 'buildings' / (entry['id'] + '.json')}")
            record_name = f"buildings/{entry['id']}.json"
            kept.update([*entry["files"], record_name])
            if root == stage:
                moves[entry["id"]] = [(stage / name, out / name) for name in [*entry["files"], record_name]]
    block_files = [path.name for path in sorted(stage.iterdir()) if path.is_file()]
    targets = [target for pairs in moves.values() for _, target in pairs]
    for target in targets + [out / name for name in [*block_files, *OPTIONAL_BLOCK_FILES]]:
        refuse_link(target)
    for building_id, pairs in moves.items():
        (out / f"buildings/{building_id}.json").unlink(missing_ok=True)
        for source, target in pairs:
            move_file(source, target)
    known = {entry["id"] for entry in buildings} | set(pruned)
    for path in building_files(out / "buildings", known):
        if f"buildings/{path.name}" not in kept:
            path.unlink()
    for name in OPTIONAL_BLOCK_FILES:  # an earlier run's, with --mesh (--mesh-formats) or --cityjson
        if not (stage / name).exists():
            (out / name).unlink(missing_ok=True)
    move_files(stage, out, last=["manifest.json"])
    shutil.rmtree(stage)
