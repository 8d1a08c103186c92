"""The file-system generator (issue 39 item 10): batch runs into output folders composed to harm.

A case lays out, in a folder of its own: ``inputs/`` (a block of 1 to 3 houses drawn by examples/make_block.py:
its orthophoto as a PNG with its world file or as a GeoTIFF, its footprints, maybe a constant nDSM), ``out/``
(OUT), ``elsewhere/`` and a file beside OUT (the user's), and decoy files of the user's in OUT. It runs batch
once (an earlier run, unless drawn otherwise), applies one to three drawn moves (``MOVES``: links in place of
what a run writes, an input linked into OUT, traversal in records' ``files``/``ply``, inputs inside OUT or equal
to OUT, tampered records, manifests and locks, inputs changed between a run and its resume, huge headers), then
runs batch again: in this process, or as two subprocesses at once into the one OUT. Each run is the cheapest
real one (``--points 16 --heights default --workers 1``).

What a case is judged by (``Judgement``): no traceback; the exit status the moves call for (a move that must be
refused makes the case's expected status 2; one whose result may be either, 0 or 2); every file outside OUT
unchanged (the case folder hashed byte for byte before and after each run, links by their targets); every
input unchanged; the user's files in OUT unchanged; OUT unchanged by a refused run; the final manifest naming
only files inside OUT/buildings; and each record of a finished run equal to a fresh run's into an empty folder
(centroid, heights, the cloud's bytes): after an input changed, a difference is an earlier result kept stale.
"""
from __future__ import annotations

import collections
import hashlib
import importlib.util
import json
import math
import os
import random
import shutil
import subprocess
import sys
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from bench.fuzz.cases import checksums, run_cli

REPO = Path(__file__).resolve().parents[2]
CHEAPEST = ["--quiet", "--workers", "1", "--heights", "default", "--points", "16"]
HUGE = 100_000  # pixels a side the huge headers claim
NDSM_CELL = 0.25  # metres
LATITUDE = 50.0  # about the block's (examples/make_block.py: UTM 33N, 5540 km north), for moving footprints
VICTIM = b"the user's own file\n"


def make_block(folder: Path, count: int) -> dict:
    spec = importlib.util.spec_from_file_location("make_block", REPO / "examples" / "make_block.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.make_block(folder, count=count, world_file=True) | {"module": module}


def write_ndsm(path: Path, height: float, shape) -> None:
    from engine.geo.orthophoto import write_geotiff

    write_geotiff(path, np.full(shape, height, np.float32), (NDSM_CELL, 0, 500000.0, 0, -NDSM_CELL, 5540000.0),
                  "EPSG:32633")


def sparse_geotiff(path: Path, bands: int, dtype: str) -> None:
    """A GeoTIFF whose header says HUGE x HUGE pixels, none of its tiles written (a few MB)."""
    import rasterio
    from affine import Affine

    with rasterio.open(path, "w", driver="GTiff", width=HUGE, height=HUGE, count=bands, dtype=dtype,
                       crs="EPSG:32633", transform=Affine(0.1, 0, 500000.0, 0, -0.1, 5540000.0), tiled=True,
                       compress="deflate", sparse_ok=True, bigtiff="yes"):
        pass


def huge_png(path: Path) -> None:
    """A PNG whose header says HUGE x HUGE pixels, with a few bytes of data."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")

    header = HUGE.to_bytes(4, "big") * 2 + bytes([8, 2, 0, 0, 0])
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 16))
                     + chunk(b"IEND", b""))


def sources(root: Path) -> Path:
    """The blocks of 1 to 3 houses (with an nDSM each and their outlines) and the huge GeoTIFFs, made once."""
    folder = root / "sources"
    if not (folder / "huge-ndsm.tif").exists():
        for count in (1, 2, 3):
            made = make_block(folder / str(count), count)
            height, width = made["shape"]
            shape = (round(height * made["module"].GSD / NDSM_CELL), round(width * made["module"].GSD / NDSM_CELL))
            write_ndsm(folder / str(count) / "ndsm.tif", 9.0, shape)
            (folder / str(count) / "houses.json").write_text(json.dumps(
                {"shape": [height, width], "ndsm_shape": shape,
                 "outlines": [np.asarray(house["outline"]).tolist() for house in made["houses"]]}))
        sparse_geotiff(folder / "huge.tif", 3, "uint8")
        sparse_geotiff(folder / "huge-ndsm.tif", 1, "float32")
    return folder


@dataclass
class Case:
    folder: Path
    image: Path
    footprints: Path
    ndsm: Path | None
    out: Path  # what --out names
    flags: list
    facts: dict  # the block's shape, nDSM shape and house outlines (metres)
    earlier: bool = False  # whether an earlier run finished in OUT
    applied: list = field(default_factory=list)  # "move: variant" of each move applied
    effects: set = field(default_factory=set)  # "refused", "done", "either" of each
    changed_input: bool = False
    decoys: dict = field(default_factory=dict)  # the user's files in OUT: path -> bytes

    def argv(self, out: Path | None = None) -> list[str]:
        argv = ["batch", "--image", str(self.image), "--footprints", str(self.footprints), "--out",
                str(out or self.out), *CHEAPEST, *self.flags]
        return argv + (["--ndsm", str(self.ndsm)] if self.ndsm is not None else [])

    def inputs(self) -> list[Path]:
        image = self.image
        found = [image, self.footprints] + ([self.ndsm] if self.ndsm is not None else [])
        if image.suffix == ".png":
            found += [image.with_suffix(".pgw"), image.with_suffix(".prj")]
        return found

    @property
    def victim(self) -> Path:
        return self.folder / "elsewhere" / "victim.txt"

    @property
    def expected(self) -> set:
        if "refused" in self.effects:
            return {2}
        return {0, 2} if "either" in self.effects else {0}


def clear(path: Path) -> None:
    if path.is_symlink() or path.is_file():
        path.unlink()
    elif path.is_dir():
        shutil.rmtree(path)


def keeping_time(path: Path, change, keep: bool) -> None:
    """``change()`` the file at ``path``; with ``keep``, its modification time put back (cp -p, rsync -t do)."""
    stat = path.stat()
    change()
    if keep:
        os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns))


# ---------------------------------------------------------------- the moves: each returns (variant, effect) or None

def link_out(case: Case, rng: random.Random):
    """OUT itself a link to a folder of the user's choosing: the run writes there."""
    real = case.folder / "real_out"
    if case.out.exists():
        shutil.move(case.out, real)
    else:
        real.mkdir()
    case.out.symlink_to(real, target_is_directory=True)
    case.decoys = {real / path.relative_to(case.out): data for path, data in case.decoys.items()}
    return "OUT a link to another folder", "done"


LINKED = (".staging", "buildings", ".staging/buildings", ".run.lock", "buildings/H0000.ply", "buildings/H0000.json",
          ".staging/buildings/H0000.ply", "block.ply", "manifest.json", "orthophoto.png")


def link_in_out(case: Case, rng: random.Random):
    """A link where the run writes, moves or removes, to the user's folder or file."""
    name = rng.choice(LINKED)
    path = case.out / name
    clear(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    folder = name in (".staging", "buildings", ".staging/buildings")
    path.symlink_to(case.victim.parent if folder else case.victim, target_is_directory=folder)
    case.decoys = {decoy: data for decoy, data in case.decoys.items() if decoy.exists()}
    # A link named as a file the run replaces is refused; manifest.json and orthophoto.png are block files too.
    return f"{name} a link", "refused"


def record_path(case: Case, where: str) -> Path | None:
    """The committed record of the first building, a staged copy of it, or the manifest (None if absent)."""
    committed = case.out / "buildings/H0000.json"
    if not case.earlier or not committed.is_file() or committed.is_symlink():
        return None
    if where == "staged":
        staged = case.out / ".staging/buildings/H0000.json"
        if (case.out / ".staging").is_symlink() or (case.out / ".staging/buildings").is_symlink():
            return None
        staged.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(committed, staged)
        return staged
    path = case.out / "manifest.json" if where == "manifest" else committed
    try:  # an earlier move may have linked it elsewhere or broken it
        json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return None if path.is_symlink() else path


def entry_of(document: dict, path: Path) -> dict:
    return document["buildings"][0] if path.name == "manifest.json" else document


TRAVERSALS = ("../../elsewhere/victim.txt", "../elsewhere/victim.txt", "ABSOLUTE", "buildings/../../elsewhere/victim.txt",
              "buildings/through/victim.txt", "buildings\\..\\..\\elsewhere\\victim.txt", "buildings//../victim.txt",
              "buildings/../../../../../../../../tmp/victim.txt")


def traversal(case: Case, rng: random.Random):
    """A record's (committed or staged) or the manifest's ``files`` and ``ply`` naming the user's file, with
    its true size and sha256 (so a record that followed the name would find it matching)."""
    where = rng.choice(["committed", "staged", "manifest"])
    path = record_path(case, where)
    if path is None:
        return None
    bad = rng.choice(TRAVERSALS).replace("ABSOLUTE", str(case.victim))
    if bad.startswith("buildings/through/"):
        through = path.parent / "through"
        clear(through)
        through.symlink_to(case.victim.parent, target_is_directory=True)
    fields = rng.choice(["files", "ply", "both"])
    document = json.loads(path.read_text())
    entry = entry_of(document, path)
    facts = {"bytes": len(VICTIM), "sha256": hashlib.sha256(VICTIM).hexdigest()}
    if fields != "ply":
        entry["files"] = {**(entry.get("files") or {}), bad: facts}
    if fields != "files":
        entry["ply"] = bad
        entry["files"] = {**(entry.get("files") or {}), bad: facts}
    path.write_text(json.dumps(document))
    return f"{where} {fields} -> {bad}", "done"


DEEP = 200_000


def tampered(text: str, path: Path, kind: str, cut: int) -> bytes:
    """The record or manifest ``text`` tampered as ``kind``."""
    whole = {"deep list": "[" * DEEP + "]" * DEEP, "deep object": '{"a":' * DEEP + "1" + "}" * DEEP,
             "a list": "[" + text + "]", "a number": "5", "null": "null", "empty": "", "a string": '"done"',
             "truncated": text[:cut % max(len(text), 1)]}
    if kind in whole:
        return whole[kind].encode()
    if kind == "not UTF-8":
        return b"\xff\xfe" + text.encode()
    document = json.loads(text)
    entry = entry_of(document, path)
    change = {"files a list": lambda: entry.update(files=list(entry.get("files") or [])),
              "files of strings": lambda: entry.update(files={name: "x" for name in entry.get("files") or {}}),
              "ply a number": lambda: entry.update(ply=7),
              "status a list": lambda: entry.update(status=["done"]),
              "id a number": lambda: entry.update(id=0),
              "version text": lambda: document.update(version="2"),
              "settings text": lambda: document.update(settings="x"),
              "heights NaN": lambda: entry.update(eave_height=math.nan, top_height=math.inf),
              "done NaN": lambda: document.update(done=math.nan),
              "done infinite": lambda: document.update(done=math.inf),
              "done text": lambda: document.update(done="2"),
              "buildings an object": lambda: document.update(buildings={}),
              "a deep value": lambda: entry.update(warnings=json.loads("[" * 500 + "]" * 500))}[kind]
    change()
    return json.dumps(document, allow_nan=True).encode()


TAMPERS = ("deep list", "deep object", "a list", "a number", "null", "empty", "a string", "truncated", "not UTF-8",
           "files a list", "files of strings", "ply a number", "status a list", "id a number", "version text",
           "settings text", "heights NaN", "done NaN", "done infinite", "done text", "buildings an object",
           "a deep value")
LOCKS = {"junk": ("not a lock", "refused"), "deep": ("[" * DEEP + "]" * DEEP, "refused"),
         "a live run of this host": (None, "refused"), "a run of another host": (None, "refused"),
         "a killed run": (None, "done"), "pid text": ('{"pid": "x", "host": "h", "started": "s"}', "refused")}


def tamper(case: Case, rng: random.Random):
    """A record, a staged record or the manifest of the earlier run tampered, or a lock left in OUT."""
    where = rng.choice(["committed", "staged", "manifest", "lock"])
    if where == "lock":
        import socket

        kind = rng.choice(sorted(LOCKS))
        text, effect = LOCKS[kind]
        if text is None:
            gone = subprocess.Popen(["true"])
            gone.wait()
            pid, host = {"a live run of this host": (os.getpid(), socket.gethostname()),
                         "a run of another host": (1, "another-machine"),
                         "a killed run": (gone.pid, socket.gethostname())}[kind]
            text = json.dumps({"pid": pid, "host": host, "started": "2026-01-01T00:00:00+0000"})
        if case.out.is_dir() and not (case.out / ".run.lock").is_symlink():
            (case.out / ".run.lock").write_text(text)
            return f"lock: {kind}", effect
        return None
    path = record_path(case, where)
    if path is None:
        return None
    kind = rng.choice(TAMPERS)
    path.write_bytes(tampered(path.read_text(), path, kind, rng.randrange(10**6)))
    return f"{where}: {kind}", "done"


def move_footprint(case: Case, number: int, east: float, north: float) -> None:
    document = json.loads(case.footprints.read_text())
    feature = document["features"][number]
    degrees = (east / (111_320.0 * math.cos(math.radians(LATITUDE))), north / 111_320.0)

    def moved(coordinates):
        if isinstance(coordinates[0], (int, float)):
            return [coordinates[0] + degrees[0], coordinates[1] + degrees[1], *coordinates[2:]]
        return [moved(inner) for inner in coordinates]

    feature["geometry"]["coordinates"] = moved(feature["geometry"]["coordinates"])
    case.footprints.write_text(json.dumps(document))


def repaint(case: Case, number: int, value: int) -> None:
    """The orthophoto's pixels over house ``number`` painted ``value`` (its size, format and georeference kept)."""
    import cv2

    from engine.geo.orthophoto import write_geotiff

    outline = np.asarray(case.facts["outlines"][number])
    columns = np.clip(((outline[:, 0] - 500000.0) / 0.1).astype(int), 0, None)
    rows = np.clip(((5540000.0 - outline[:, 1]) / 0.1).astype(int), 0, None)
    if case.image.suffix == ".png":
        pixels = cv2.imread(str(case.image), cv2.IMREAD_UNCHANGED)
        pixels[rows.min():rows.max(), columns.min():columns.max()] = value
        cv2.imwrite(str(case.image), pixels)
    else:
        import rasterio

        with rasterio.open(case.image) as source:
            pixels, transform, crs = source.read(), tuple(source.transform)[:6], source.crs
        pixels[:, rows.min():rows.max(), columns.min():columns.max()] = value
        write_geotiff(case.image, np.moveaxis(pixels, 0, -1), transform, crs)


def change_input(case: Case, rng: random.Random):
    """An input changed after the earlier run: its resume must redo what was made from it."""
    kind = rng.choice(["footprint moved", "attribute changed", "image pixels changed", "surface model changed"])
    keep = rng.random() < 0.5  # the file's modification time put back
    if not case.earlier or case.image.suffix not in (".png", ".tif") or case.image.name.startswith("huge"):
        return None
    number = rng.randrange(len(case.facts["outlines"]))
    if kind == "footprint moved":
        east, north = rng.choice([(3.0, 0.0), (0.0, -2.0), (1.0, 1.0), (-0.5, 0.0)])
        keeping_time(case.footprints, lambda: move_footprint(case, number, east, north), keep)
        variant = f"house {number} moved {east} m east, {north} m north"
    elif kind == "attribute changed":
        height = rng.choice([6.5, 15.0, 40.0, None])

        def attribute():
            document = json.loads(case.footprints.read_text())
            properties = document["features"][number].setdefault("properties", {})
            if height is None:
                properties.pop("height", None)
                properties.pop("roof:height", None)
            else:
                properties["height"] = height
            case.footprints.write_text(json.dumps(document))

        keeping_time(case.footprints, attribute, keep)
        variant = f"house {number} height {height}"
    elif kind == "image pixels changed":
        value = rng.choice([0, 128, 255])
        keeping_time(case.image, lambda: repaint(case, number, value), keep)
        variant = f"house {number} painted {value}"
    else:
        if case.ndsm is None:
            return None
        height = rng.choice([4.0, 12.5, 20.0])
        keeping_time(case.ndsm, lambda: write_ndsm(case.ndsm, height, case.facts["ndsm_shape"]), keep)
        variant = f"nDSM {height} m"
    case.changed_input = True
    return f"{kind}: {variant}{', its time kept' if keep else ''}", "done"


def huge_header(case: Case, rng: random.Random):
    """An input whose header claims HUGE x HUGE pixels: the orthophoto (refused) or the nDSM (read in windows
    or refused)."""
    kind = rng.choice(["orthophoto PNG", "orthophoto GeoTIFF", "nDSM GeoTIFF"])
    inputs, made = case.folder / "inputs", case.folder.parent / "sources"
    if kind == "orthophoto PNG":
        image = inputs / "huge.png"
        huge_png(image)
        if case.image.suffix == ".png":
            for suffix in (".pgw", ".prj"):
                shutil.copy(case.image.with_suffix(suffix), image.with_suffix(suffix))
        else:
            image.with_suffix(".pgw").write_text("0.1\n0\n0\n-0.1\n500000.05\n5539999.95\n")
            image.with_suffix(".prj").write_text("EPSG:32633")
        case.image = image
        return kind, "refused"
    if kind == "orthophoto GeoTIFF":
        case.image = Path(shutil.copy(made / "huge.tif", inputs / "huge.tif"))
        return kind, "refused"
    case.ndsm = Path(shutil.copy(made / "huge-ndsm.tif", inputs / "huge-ndsm.tif"))
    return kind, "either"


def input_in_out(case: Case, rng: random.Random):
    """An input inside OUT (linked there, copied there), or OUT that is or holds an input: refused up front."""
    kind = rng.choice(["footprints linked into OUT", "image linked into OUT", "inputs copied into OUT",
                       "--out the inputs' folder", "--out the image", "--out the footprints", "--out above the inputs",
                       "--out the nDSM"])
    inputs = case.folder / "inputs"
    if kind == "footprints linked into OUT" and not (case.out / "buildings").is_symlink() and case.out.is_dir():
        inside = case.out / "buildings" / "footprints.geojson"
        inside.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(case.footprints, inside)
        case.footprints.symlink_to(inside)
    elif kind == "image linked into OUT" and case.out.is_dir():
        inside = case.out / f"photo{case.image.suffix}"
        shutil.copy(case.image, inside)
        link = inputs / f"linked{case.image.suffix}"
        link.symlink_to(inside)
        if case.image.suffix == ".png":
            for suffix in (".pgw", ".prj"):
                shutil.copy(case.image.with_suffix(suffix), link.with_suffix(suffix))
        case.image = link
    elif kind == "inputs copied into OUT" and case.out.is_dir():
        copied = case.out / "inputs"
        shutil.copytree(inputs, copied, symlinks=True)
        case.image, case.footprints = copied / case.image.name, copied / case.footprints.name
        case.ndsm = copied / case.ndsm.name if case.ndsm is not None else None
    elif kind.startswith("--out"):
        out = {"--out the inputs' folder": inputs, "--out the image": case.image, "--out the footprints":
               case.footprints, "--out above the inputs": case.folder, "--out the nDSM": case.ndsm}[kind]
        if out is None:
            return None
        case.out = out
    else:
        return None
    return kind, "refused"


MOVES = {"OUT a link": link_out, "a link in OUT": link_in_out, "traversal in a record": traversal,
         "tampered": tamper, "input changed": change_input, "huge header": huge_header,
         "input inside OUT": input_in_out}  # applied in this order
DRAWN = [*MOVES, "input changed", "input changed", "input changed", "traversal in a record", "tampered"]  # more often


# ---------------------------------------------------------------- laying out, running and judging

OUT_DECOYS = {"notes.txt": b"my notes\n", "buildings/survey.xlsx": b"PK\x03\x04 a spreadsheet",
              "buildings/H0000.notes.txt": b"notes on H0000", "buildings/old.json": b'{"id": "other"}',
              "block.ply.bak": b"my backup", ".hidden": b"mine"}


def case_of(rng: random.Random, root: Path) -> tuple:
    """(case, how the final run runs): the layout drawn, the earlier run done, the moves applied."""
    count = rng.randint(1, 3)
    made = sources(root) / str(count)
    folder = root / "case"
    clear(folder)
    inputs = folder / "inputs"
    inputs.mkdir(parents=True)
    if rng.random() < 0.5:
        image = Path(shutil.copy(made / "block.png", inputs / "orthophoto.png"))
        for suffix in (".pgw", ".prj"):
            shutil.copy(made / f"block{suffix}", inputs / f"orthophoto{suffix}")
    else:
        image = Path(shutil.copy(made / "block.tif", inputs / "orthophoto.tif"))
    footprints = Path(shutil.copy(made / "block.geojson", inputs / "footprints.geojson"))
    ndsm = Path(shutil.copy(made / "ndsm.tif", inputs / "ndsm.tif")) if rng.random() < 0.5 else None
    (folder / "elsewhere" / "sub").mkdir(parents=True)
    for path, data in ((folder / "elsewhere/victim.txt", VICTIM), (folder / "elsewhere/sub/notes.md", b"# mine\n"),
                       (folder / "report.docx", b"PK\x03\x04 beside OUT"), (inputs / "readme.txt", b"about these")):
        path.write_bytes(data)
    flags = rng.choice([[], [], ["--cityjson"], ["--batch-size", "1"], ["--limit", "1"]])
    case = Case(folder, image, footprints, ndsm, folder / "out", flags, json.loads((made / "houses.json").read_text()))
    decoys = rng.sample(sorted(OUT_DECOYS), rng.randint(0, 3))
    before = rng.random() < 0.5  # the user's files in OUT before the earlier run (a folder not ours) or after

    def lay_decoys():
        for name in decoys:
            (case.out / name).parent.mkdir(parents=True, exist_ok=True)
            (case.out / name).write_bytes(OUT_DECOYS[name])
            case.decoys[case.out / name] = OUT_DECOYS[name]

    if before:
        lay_decoys()
    runs = []
    if rng.choice([True, True, True, False]):
        runs.append(judged_run(case, case.argv(), {0, 2}))
        case.earlier = runs[-1]["status"] == 0
    if not before:
        lay_decoys()
    if case.decoys and not case.earlier:  # a first run into a folder of the user's files may ask for another
        case.applied.append(f"the user's files in OUT: {', '.join(decoys)}")
        case.effects.add("either")
    for name in sorted(set(rng.choices(DRAWN, k=rng.randint(1, 3))), key=list(MOVES).index):
        applied = MOVES[name](case, rng)
        if applied is not None:
            case.applied.append(f"{name}: {applied[0]}")
            case.effects.add(applied[1])
    concurrent = rng.choice([False] * 7 + [True])
    return case, concurrent, runs


def snapshot(case: Case) -> dict:
    """Everything in the case folder outside OUT: each file's sha256, each link's target, each folder."""
    outs = {case.out.resolve()} if case.out.is_dir() else set()
    found = {}
    for top, folders, files in os.walk(case.folder):
        top = Path(top)
        folders[:] = [name for name in folders if (top / name).resolve() not in outs or (top / name).is_symlink()]
        for name in folders + files:
            path = top / name
            if path.is_symlink():
                found[str(path)] = "-> " + os.readlink(path)
            elif path.is_file():
                found[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
            else:
                found[str(path)] = "folder"
    return found


def input_sums(case: Case) -> dict:
    sums = {}
    for path in case.inputs():
        real = path.resolve()
        sums[str(path)] = hashlib.sha256(real.read_bytes()).hexdigest() if real.is_file() else "missing"
    return sums


def changed(before: dict, after: dict) -> list[str]:
    return sorted(path for path in set(before) | set(after) if before.get(path) != after.get(path))


def judged_run(case: Case, argv: list[str], expected: set, concurrent: bool = False) -> dict:
    """One run (or two at once) of ``argv``, with what it changed that it must not have."""
    outside, inputs = snapshot(case), input_sums(case)
    decoys = {path: data for path, data in case.decoys.items() if path.is_file()}
    out = checksums(case.out)
    if concurrent:
        statuses, stderrs = two_at_once(argv)
    else:
        outcome = run_cli(argv, case.folder / "no earlier run", [])
        statuses, stderrs = [outcome.status], [outcome.error or outcome.stderr]
    # A refused run leaves OUT's files as they were (what it staged for a resume is new, and may stay).
    out_changed = changed(out, {path: digest for path, digest in checksums(case.out).items() if path in out}) \
        if statuses == [2] else []
    problems = []
    if concurrent and expected == {0}:  # one of two may be refused, naming the other (checked below)
        expected = {0, 2} if 0 in statuses else expected
    if any(status not in expected for status in statuses):
        problems.append(f"exit {statuses}, expected {sorted(expected)}")
    if concurrent and 2 in statuses and 0 in statuses and not any("another run is writing" in text
                                                                   for text in stderrs):
        problems.append("the refused run of two does not name the other")
    if any(status == 2 and len(text.strip().splitlines()) > 3 for status, text in zip(statuses, stderrs)):
        problems.append("a refusal of more than three lines")
    return {"argv": argv, "status": max(statuses, key=lambda status: status == 0), "statuses": statuses,
            "stderr": "\n".join(stderrs), "tracebacks": sum("Traceback" in text for text in stderrs),
            "outside": changed(outside, snapshot(case)), "inputs": changed(inputs, input_sums(case)),
            "decoys": sorted(str(path) for path, data in decoys.items()
                             if not path.is_file() or path.read_bytes() != data),
            "out changed": out_changed, "problems": problems}


def two_at_once(argv: list[str]) -> tuple[list, list]:
    """Two ``python -m engine`` processes of ``argv`` started together."""
    environment = {**os.environ, "PYTHONPATH": str(REPO)}
    processes = [subprocess.Popen([sys.executable, "-m", "engine", *argv], cwd=REPO, env=environment,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for _ in range(2)]
    stderrs = [process.communicate(timeout=600)[1] for process in processes]
    return [process.returncode for process in processes], stderrs


def results(out: Path) -> dict | None:
    """Each done building's centroid, heights and cloud bytes in OUT's manifest, by id; None without one."""
    try:
        manifest = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return None
    found = {}
    for entry in manifest["buildings"]:
        if entry["status"] == "done":
            cloud = out / entry["ply"]
            found[entry["id"]] = (entry["centroid"], entry["base_height"], entry["eave_height"], entry["top_height"],
                                  hashlib.sha256(cloud.read_bytes()).hexdigest() if cloud.is_file() else None)
    return found


def named_outside(out: Path) -> list[str]:
    """The names in OUT's manifest that are not files inside OUT/buildings."""
    from engine.batch.store import confined

    try:
        manifest = json.loads((out / "manifest.json").read_text())
    except (OSError, ValueError):
        return []
    names = [name for entry in manifest["buildings"] if entry["status"] == "done"
             for name in [entry["ply"], *entry["files"]]]
    return sorted({name for name in names if confined(out, name) is None or not confined(out, name).is_file()})


def judge(root: Path, case: Case, concurrent: bool, runs: list) -> dict:
    """The final run of a case and its checks (module docstring): the judgement of each run, and the ids whose
    record differs from a fresh run's."""
    final = judged_run(case, case.argv(), case.expected, concurrent)
    runs.append(final)
    stale, outside = [], []
    if final["status"] == 0 and case.out.is_dir():
        outside = named_outside(case.out)
        fresh = root / "fresh"
        clear(fresh)
        again = run_cli(case.argv(fresh), fresh, [])
        if again.status == 0:
            kept, made = results(case.out), results(fresh)
            stale = sorted(building for building in made if (kept or {}).get(building) != made[building])
        else:
            final["problems"].append(f"a fresh run of the same inputs: exit {again.status}: {again.stderr.strip()}")
    return {"case": case, "concurrent": concurrent, "runs": runs, "stale": stale, "named outside": outside}


def fuzz(cases: int, root: Path, seed: int = 0, first: int = 0) -> dict:
    """Run cases ``first`` to ``first + cases`` of ``seed`` (case K draws from random.Random(f"{seed}-{K}"), so
    one case re-runs alone); the counts, the bad cases, the moves applied and the moves among the bad cases."""
    counts, bad, moves, applied = collections.Counter(), [], collections.Counter(), collections.Counter()
    for number in range(first, first + cases):
        case, concurrent, runs = case_of(random.Random(f"{seed}-{number}"), root)
        judgement = judge(root, case, concurrent, runs) | {"number": number}
        counts["cases"] += 1
        counts["runs"] += sum(len(run["statuses"]) for run in runs)
        counts["concurrent"] += concurrent
        counts["changed input"] += case.changed_input
        applied.update(move.split(":")[0] for move in case.applied)
        for run in runs:
            counts["tracebacks"] += run["tracebacks"]
            for name in ("outside", "inputs", "decoys", "out changed"):
                counts[name] += len(run[name])
        problems = [problem for run in runs for problem in run["problems"]]
        counts["unexpected status"] += bool(problems)
        counts["named outside"] += len(judgement["named outside"])
        if judgement["stale"]:
            counts["stale kept" if case.changed_input else "differs from fresh"] += 1
        if problems or judgement["stale"] or judgement["named outside"] or any(
                run["tracebacks"] or run["outside"] or run["inputs"] or run["decoys"] or run["out changed"]
                for run in runs):
            bad.append(judgement)
            moves.update(move.split(":")[0] for move in case.applied)
    return {"counts": counts, "bad": bad, "moves": moves, "applied": applied}


def report(result: dict, seconds: float, show: int) -> str:
    counts = result["counts"]
    lines = [f"filesystem: {counts['cases']} cases ({counts['runs']} runs, {counts['concurrent']} with two at once, "
             f"{counts['changed input']} with an input changed), {counts['tracebacks']} tracebacks, "
             f"{counts['outside']} files outside OUT changed, {counts['inputs']} inputs changed, {counts['decoys']} "
             f"of the user's files in OUT changed, {counts['out changed']} files of OUT changed by a refused run, "
             f"{counts['stale kept']} earlier results kept stale after an input changed, {counts['differs from fresh']}"
             f" other results unlike a fresh run's, {counts['named outside']} manifest names outside OUT/buildings, "
             f"{counts['unexpected status']} cases of unexpected status ({seconds:.0f} s)"]
    lines.append("moves applied: " + ", ".join(f"{name} {n}" for name, n in result["applied"].most_common()))
    if result["moves"]:
        lines.append("moves among the bad cases: " + ", ".join(f"{name} {n}" for name, n in result["moves"].most_common()))
    for judgement in result["bad"][:show]:
        case = judgement["case"]
        lines.append(f"--- case {judgement['number']}: {'; '.join(case.applied) or 'no move'}"
                     f"{' (two at once)' if judgement['concurrent'] else ''}")
        for run in judgement["runs"]:
            lines.append(f"  {' '.join(run['argv'])}\n  exit {run['statuses']}: {run['stderr'].strip()[-1500:]}")
            for name in ("problems", "outside", "inputs", "decoys", "out changed"):
                if run[name]:
                    lines.append(f"  {name}: {run[name][:6]}")
        for name in ("stale", "named outside"):
            if judgement[name]:
                lines.append(f"  {name}: {judgement[name]}")
    return "\n".join(lines)


def main(cases: int, seed: int, show: int, root: Path, first: int = 0) -> int:
    started = time.monotonic()
    result = fuzz(cases, root, seed, first)
    print(report(result, time.monotonic() - started, show))
    return 0 if not result["bad"] else 1
