"""A run's records on disk: each building's record, what resume reads back, the staging folder and the commit.

Stage, then commit: a run writes its buildings and block files into ``OUT/.staging`` and moves them into OUT
only at its end (the manifest last), removing the old files of its buildings it did not do; other buildings'
records in OUT stay unless pruned (``--prune``: those no longer in the footprints). A run that did no
building, or fewer than the earlier run in OUT because some failed, commits nothing (:func:`check_commit`).
A building's record is written after its files, with their sizes and sha256 and what it was made from (its
``inputs``: :func:`building_inputs`); resume takes a done record made with the same settings in the same batch
from the same inputs whose files still match it (:func:`resumed_entry`); any other is redone, and why is told
(:func:`redo_reason`).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import tempfile
import time
from contextlib import contextmanager
from dataclasses import asdict, is_dataclass
from pathlib import Path, PurePosixPath

from ..core.files import FILE_MODE, STAGING_PREFIX, atomic_path, matches, move_file, move_files
from ..errors import EngineError

MANIFEST_VERSION = 3  # 2: a record has its files' sizes and sha256 and its batch; 3: its inputs. Older: redone
# (a record of 3 whose inputs lack some of INPUT_CHANGES, "surface" and "block" added later, is older too)
RUN_FIELDS = ("version", "settings", "batch", "inputs")
OLDER_RELEASE = "made by an older release"  # the reason a record without inputs is redone
INPUT_CHANGES = {"footprint": "footprint moved", "attributes": "attributes changed", "pixels": "image changed",
                 "surface": "surface model changed", "block": "the block changed (its origin, sun, view or neighbours)"}
OPTIONAL_BLOCK_FILES = ("block.glb", "block.obj", "block.mtl", "block.solid.ply", "block.city.json", "block.city.jsonl")  # what a building's record holds beyond its manifest entry
BLOCK_FILES = ("block.ply", "block.las", "orthophoto.png", "manifest.json", *OPTIONAL_BLOCK_FILES)  # a commit's in OUT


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
    """Refuse links in place of the folders a run writes in, of the block files its commit replaces or removes
    (BLOCK_FILES), and of the files of ``building_ids`` it may replace or remove, before any work: a run refused
    at its commit would have rewritten staged records and removed leftovers in OUT already."""
    for folder in (out / "buildings", stage, stage / "buildings"):
        refuse_link(folder)
    for name in BLOCK_FILES:
        refuse_link(out / name)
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
OS_LITTER = {".DS_Store", "Thumbs.db", "desktop.ini"}  # what file browsers leave in any folder they show


def is_ours(out: Path) -> bool:
    """Whether OUT holds a run of ours: its manifest, staging folder or lock, or a building record of ours."""
    try:
        manifest = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError, RecursionError):
        manifest = None
    return isinstance(manifest, dict) and "version" in manifest and isinstance(manifest.get("buildings"), list) \
        or (out / STAGING_PREFIX).is_dir() or (out / LOCK_NAME).is_file() \
        or (out / "buildings").is_dir() and bool(record_ids(out / "buildings"))


def check_ours(out: Path) -> None:
    """Refuse, in one line, a first run into a folder that holds files and no run of ours: its files would be
    mixed with a block's (and the add-on would load whatever manifest is there)."""
    if not out.is_dir():
        return
    names = sorted(path.name for path in out.iterdir() if path.name not in OS_LITTER)
    if names and not is_ours(out):
        raise EngineError(f"--out {out} holds {len(names)} files or folders of its own (e.g. {names[0]}) and no run "
                          f"of this project: give an empty folder, or a new sub-folder (e.g. --out "
                          f"{out / 'aim2pc-block'})")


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
    """Hold OUT for this run: a lock file naming this process, made exclusively (:func:`make_lock`), removed at
    the end. Another run's lock is refused with one line naming it; one whose process is gone from this host (a
    killed run) is taken over (:func:`take_over`). Yields the note to report when it was (else None)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / LOCK_NAME
    refuse_link(path)
    mine = json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                       "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
    note = None
    for _ in range(3):  # two runs starting together may each see the other's lock come and go
        if make_lock(path, mine):
            break
        try:
            text = path.read_text()
            other = json.loads(text)
            pid, host, started = int(other["pid"]), str(other["host"]), str(other["started"])
        except FileNotFoundError:  # its run ended (or took it over) since: try again
            continue
        except (OSError, ValueError, TypeError, KeyError, RecursionError):
            raise EngineError(f"{path} is not a lock this project wrote: if no run is writing {out}, remove "
                              f"it") from None
        if host != socket.gethostname() or running(pid):
            raise EngineError(f"another run is writing {out} (pid {pid} on {host}, started {started}): wait for "
                              f"it, or give another --out; if it is gone, remove {path}")
        if take_over(path, text):
            note = f"took over the lock of a run that stopped without finishing (pid {pid} on {host}, started " \
                   f"{started})"
    else:
        raise EngineError(f"another run is writing {out}: its lock changed while this run started: wait for it, or "
                          f"give another --out")
    try:
        yield note
    finally:
        path.unlink(missing_ok=True)


def make_lock(path: Path, text: str) -> bool:
    """Make the lock file ``path`` holding ``text``, whole from its first instant: written beside it, then
    hard-linked in place, which fails where a lock exists (a run starting at the same moment must never read
    it empty and refuse it as not ours); False where one exists."""
    handle, temporary = tempfile.mkstemp(prefix=f"{path.name}.", suffix=".part", dir=path.parent)
    try:
        with os.fdopen(handle, "w") as written:
            written.write(text)
        os.chmod(temporary, FILE_MODE)
        try:
            os.link(temporary, path)
        except FileExistsError:
            return False
        except OSError:  # a filesystem without hard links: made exclusively, then written
            try:
                handle = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, FILE_MODE)
            except FileExistsError:
                return False
            with os.fdopen(handle, "w") as written:
                written.write(text)
        return True
    finally:
        os.unlink(temporary)


def take_over(path: Path, text: str) -> bool:
    """Remove the lock ``path`` of a run found gone, whose lock held ``text``: moved aside first (one run of two
    taking it over at once can), and put back if what was moved is not that lock (another run's, made since);
    whether it was removed."""
    aside = path.with_name(f"{path.name}.{os.getpid()}.stale")
    try:
        os.rename(path, aside)
    except FileNotFoundError:
        return False
    try:
        if aside.read_text() == text:
            return True
        try:
            os.link(aside, path)
        except FileExistsError:
            pass
        return False
    finally:
        aside.unlink()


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


def digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def building_inputs(footprint, plan, photo, image_identity: dict, origin, cues) -> dict:
    """What a building is made from, as its record keeps it: digests of its footprint's geometry (as read, in
    the image's CRS) and of its attributes, the image's file identity, a digest of the pixels it is read
    from (its ``plan``'s window: col0, row0, col1, row1) with the image's georeference, a digest of what the
    surface model gave it (its reading and roof: the cells read, so a model rewritten with its size and time
    kept is seen, at no cost beyond the read), and a digest of what the block gave it (``origin``, which its
    files' x, y are relative to and which moves with any footprint at the block's edge; the sun and the view
    of ``cues``, its known heights and fallback (from its neighbours'); the footprints in its shadow's window).
    The pixels decide for the image: an image re-saved, or changed away from the building, keeps it."""
    col0, row0, col1, row1 = window = plan.window
    pixels = hashlib.sha256(json.dumps([list(photo.transform), photo.crs, list(window)]).encode())
    pixels.update(photo.rgb[row0:row1, col0:col1].tobytes())
    surface = hashlib.sha256(json.dumps(asdict(plan.surface) if plan.surface is not None else None,
                                           default=plain).encode())
    if plan.surface_roof is not None:
        surface.update(json.dumps([plan.surface_roof.shape, str(plan.surface_roof.dtype)]).encode())
        surface.update(plan.surface_roof.tobytes())
    # Not cues.image_reason: only the reason text of a building on the default says it, and it moves with any of
    # the sampled footprints (a block whose image gives no heights would be redone whole for a word).
    block = [list(origin), cues.sun, cues.view, cues.known.get(plan.id), cues.fallbacks.get(plan.id),
             [neighbour.wkb_hex for neighbour in plan.neighbours]]
    return {"footprint": digest(footprint.geometry.wkb),
            "attributes": digest(json.dumps(footprint.attributes, sort_keys=True, default=str).encode()),
            "image": image_identity, "pixels": pixels.hexdigest(), "surface": surface.hexdigest(),
            "block": digest(json.dumps(block, sort_keys=True, default=plain).encode())}


def plain(value):
    """``value`` (a dataclass such as engine.heights.rule.Fallback, or another object) as JSON can hold it."""
    return asdict(value) if is_dataclass(value) else str(value)


def split_batch(plan: dict, building_id: str) -> tuple[dict, dict | None]:
    """A batch's plan ({"seed", "ids", "inputs": {id: building_inputs}}) as one building's record keeps it: the
    batch (seed and ids) and that building's inputs."""
    return {key: value for key, value in plan.items() if key != "inputs"}, plan.get("inputs", {}).get(building_id)


def write_record(root: Path, entry: dict, settings, plan: dict) -> dict:
    """A building's record (in OUT or its staging folder), written after its files, with its batch and inputs
    from its batch's ``plan`` (:func:`split_batch`); returns the entry."""
    batch, inputs = split_batch(plan, entry["id"])
    write_json(root / f"buildings/{entry['id']}.json",
               {**entry, "version": MANIFEST_VERSION, "settings": asdict(settings), "batch": batch,
                "inputs": inputs})
    return entry


def read_record(root: Path, building_id: str) -> dict | None:
    """The building's record in ``root`` (OUT or its staging folder) as stored, or None (none, or not ours)."""
    try:
        entry = json.loads((root / f"buildings/{building_id}.json").read_text())
    except (OSError, ValueError, RecursionError):
        return None
    return entry if isinstance(entry, dict) and entry.get("id") == building_id else None


def redo_reason(entry: dict, settings, plan: dict) -> str | None:
    """Why a stored record cannot stand for its building in this run (its batch's ``plan``), or None if it can:
    made by an older release (no inputs, or not all of INPUT_CHANGES), with other settings (the surface model's
    identity is one), in another batch, or from other inputs (INPUT_CHANGES)."""
    batch, inputs = split_batch(plan, entry["id"])
    if entry.get("version") != MANIFEST_VERSION or not isinstance(entry.get("inputs"), dict) \
            or not all(key in entry["inputs"] for key in INPUT_CHANGES):  # without "surface" and "block": older
        return OLDER_RELEASE
    stored = entry.get("settings")
    if stored != asdict(settings):
        same_else = isinstance(stored, dict) and {**stored, "surface_identity": None} == \
            {**asdict(settings), "surface_identity": None}
        return "surface model changed" if same_else else "settings changed"
    if entry.get("batch") != batch:
        return "its batch changed"
    changed = [key for key in INPUT_CHANGES if entry["inputs"].get(key) != (inputs or {}).get(key)]
    # What follows from the building's own change is not told again: a moved footprint is read from other pixels
    # and cells of the surface model, and its own footprint or attributes change what the block gives it.
    if "footprint" in changed:
        changed = [key for key in changed if key not in ("pixels", "surface", "block")]
    if "attributes" in changed and "block" in changed:
        changed.remove("block")
    return " and ".join(INPUT_CHANGES[key] for key in changed) or None


def stored_entry(root: Path, building_id: str, settings, plan: dict) -> dict | None:
    """A building's record in ``root``, without the run's fields, if it can stand for the building in this run
    (:func:`redo_reason`); else None."""
    entry = read_record(root, building_id)
    if entry is None or redo_reason(entry, settings, plan) is not None:
        return None
    for name in RUN_FIELDS:
        entry.pop(name)
    return entry


def resumed_entry(roots, building_id: str, settings, plan: dict):
    """((entry, root) of the first of ``roots`` holding a done record of the building (stored_entry) whose
    files are all :func:`confined` and still have the record's sizes and sha256, or None; why a done record
    found was not taken, or None)."""
    why = None
    for root in roots:
        stored = read_record(root, building_id)
        if stored is None or stored.get("status") != "done":
            continue
        entry = stored_entry(root, building_id, settings, plan)
        if entry is not None and record_paths_confined(root, entry) \
                and all(matches(root / name, facts) for name, facts in entry["files"].items()):
            return (entry, root), None
        why = why or (redo_reason(stored, settings, plan) or "its files changed")
    return None, why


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
    earlier = earlier_done(out)
    if failed and earlier > done:
        raise EngineError(f"kept the earlier run in {out} ({earlier} buildings done): this run did {done} and "
                          f"{len(failed)} failed{why}; fix that, or remove {out / 'manifest.json'} to write this "
                          f"run's block instead (a re-run resumes its buildings)")


def earlier_done(out: Path) -> int:
    """How many buildings OUT's manifest says were done; 0 where it is none of ours: missing, unreadable, not
    JSON, nested past the parser's depth (a RecursionError, not a ValueError), not an object, or its ``done`` not
    a whole number (NaN, infinite, text): a damaged manifest is replaced, never followed."""
    try:
        manifest = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError, RecursionError):
        return 0
    done = manifest.get("done") if isinstance(manifest, dict) else None
    return done if isinstance(done, int) and not isinstance(done, bool) and done >= 0 else 0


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
