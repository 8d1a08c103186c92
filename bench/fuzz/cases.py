"""Generated inputs for the engine's commands, and what running one did.

A case is one command line (``python -m engine COMMAND ...``) drawn by hypothesis strategies: option values
(NaN, infinity, negative, huge, text), image files (truncated, wrong extension, zero-sized, huge, NaN-filled,
1-pixel, random bytes), GeoJSON documents (features of every JSON kind, geometries with string coordinates,
short rings, NaN) and RoofGraphDataset folders with parts missing or broken. It runs in this process
(``engine.cli.main``, what ``python -m engine`` runs), its output captured, and is judged by ``Outcome``: a
clean refusal (exit 2, at most three lines on stderr, no traceback), a valid result (exit 0 and its outputs
exist), or neither; and whether any file of an earlier run (the folder or file its --out names, filled
before the case) changed while the case was refused.

tests/test_fuzz.py runs a few of each under pytest; ``python -m bench.fuzz.run`` thousands.
"""
from __future__ import annotations

import contextlib
import hashlib
import io
import json
import shutil
import struct
import traceback
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from hypothesis import strategies as st

COMMANDS = ("reconstruct", "batch", "segment", "prepare")
CRS = "EPSG:25832"
ORIGIN = (500000.0, 5700000.0)  # the orthophoto's top-left corner in CRS
GSD = 0.1
SIDE = 96  # the orthophoto's pixels a side


@dataclass
class Outcome:
    status: int | None  # the exit status; None when an exception escaped
    stderr: str
    changed: list = field(default_factory=list)  # earlier files changed although the case was refused
    error: str | None = None  # the escaped exception's traceback

    @property
    def kind(self) -> str:
        if self.error is not None or "Traceback" in self.stderr:
            return "traceback"
        if self.status == 2:
            return "refused" if len(self.stderr.strip().splitlines()) <= 3 else "long refusal"
        return "valid" if self.status == 0 else f"exit {self.status}"


def checksums(root: Path) -> dict:
    paths = [root] if root.is_file() else sorted(p for p in root.rglob("*") if p.is_file()) if root.exists() else []
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in paths}


def run_cli(argv: list[str], earlier: Path, outputs: list[Path]) -> Outcome:
    """``python -m engine ARGV`` in this process; ``earlier``: the earlier run its --out names."""
    from engine.cli import main

    before = checksums(earlier)
    stdout, stderr = io.StringIO(), io.StringIO()
    status, error = None, None
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        try:
            status = main(argv)
        except SystemExit as exit_:  # argparse
            status = exit_.code if isinstance(exit_.code, int) else 2
        except Exception:  # noqa: BLE001 - what the fuzzing looks for
            error = traceback.format_exc()
    if status == 1 and "--strict" in argv:  # prepare --strict: written, and a skip told by exit status 1
        status = 0
    outcome = Outcome(status, stderr.getvalue(), error=error)
    if status == 0 and not all(path.exists() for path in outputs):
        outcome.status, outcome.error = -1, f"exit 0 without {[str(p) for p in outputs if not p.exists()]}"
    if status != 0:
        after = checksums(earlier)
        outcome.changed = sorted(path for path in set(before) | set(after) if before.get(path) != after.get(path))
    return outcome


# ---------------------------------------------------------------- values

NUMBERS = ["nan", "inf", "-inf", "-1", "0", "1", "1e300", "-1e300", "1e-6", "1e-320", "-50", "abc", "", "0x10",
           "3", "0.3", "12", "2.5", "16", "1e9", "4294967296", "99999999999999999999"]
values = st.one_of(st.sampled_from(NUMBERS), st.floats(allow_nan=True, allow_infinity=True).map(repr),
                   st.integers(-10**12, 10**12).map(str))


def options(flags: list[str], switches: tuple = ()) -> st.SearchStrategy:
    """A few of ``flags`` with drawn values, and some of the ``switches``."""
    valued = st.lists(st.tuples(st.sampled_from(flags), values), max_size=4)
    chosen = st.lists(st.sampled_from(switches), max_size=len(switches), unique=True) if switches else st.just([])
    return st.tuples(valued, chosen).map(lambda drawn: [f"{flag}={value}" for flag, value in drawn[0]] + drawn[1])


# ---------------------------------------------------------------- files

def png_bytes(image: np.ndarray) -> bytes:
    return cv2.imencode(".png", image)[1].tobytes()


def huge_png() -> bytes:
    """A PNG whose header claims 60000 x 60000 pixels (its data is a few bytes)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", 60000, 60000, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


IMAGE_KINDS = ("valid", "truncated", "wrong extension", "zero-sized", "huge", "nan float", "flat 16-bit",
               "1-pixel", "random bytes", "text", "missing", "folder")


@st.composite
def image_file(draw, folder: Path, name: str = "image") -> Path:
    """One image file of a drawn kind in ``folder``."""
    kind = draw(st.sampled_from(IMAGE_KINDS))
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    picture = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    suffix = draw(st.sampled_from([".png", ".jpg", ".tif"])) if kind != "wrong extension" else ".jpg"
    path = folder / f"{name}{suffix}"
    if kind == "folder":
        path.mkdir()
        return path
    data = {"valid": lambda: png_bytes(picture) if suffix != ".jpg" else cv2.imencode(".jpg", picture)[1].tobytes(),
            "truncated": lambda: png_bytes(picture)[:draw(st.integers(0, 400))],
            "wrong extension": lambda: png_bytes(picture),
            "zero-sized": lambda: b"",
            "huge": huge_png,
            "nan float": lambda: cv2.imencode(".tiff", np.full((32, 32), np.nan, np.float32))[1].tobytes(),
            "flat 16-bit": lambda: cv2.imencode(".png", np.full((32, 32), 65535, np.uint16))[1].tobytes(),
            "1-pixel": lambda: png_bytes(picture[:1, :1]),
            "random bytes": lambda: rng.integers(0, 256, draw(st.integers(1, 2000)), dtype=np.uint8).tobytes(),
            "text": lambda: b"not an image\n",
            "missing": None}[kind]
    if data is not None:
        path.write_bytes(data())
    return path


ORTHOPHOTO_KINDS = ("geotiff", "no crs", "geographic", "nan float", "1-pixel", "world file", "no world file",
                    "bad world file", "rotated world file", "broken image")


@st.composite
def orthophoto(draw, folder: Path) -> Path:
    """A (mostly) georeferenced orthophoto of a drawn kind: the block's north-west corner at ORIGIN."""
    from engine.geo.orthophoto import write_geotiff

    kind = draw(st.sampled_from(ORTHOPHOTO_KINDS))
    gsd = draw(st.sampled_from([GSD, GSD, 1e-6, 0.001, 3.0, 1000.0, -GSD]))
    rgb = np.random.default_rng(draw(st.integers(0, 2**16))).integers(0, 256, (SIDE, SIDE, 3), dtype=np.uint8)
    transform = (gsd, 0.0, ORIGIN[0], 0.0, -abs(gsd), ORIGIN[1])
    if kind in ("geotiff", "no crs", "geographic", "nan float", "1-pixel"):
        path = folder / "ortho.tif"
        pixels = {"nan float": np.full((SIDE, SIDE), np.nan, np.float32), "1-pixel": rgb[:1, :1]}.get(kind, rgb)
        crs = {"no crs": None, "geographic": "EPSG:4326"}.get(kind, CRS)
        write_geotiff(path, pixels, transform, crs)
        return path
    path = folder / "ortho.png"
    path.write_bytes(png_bytes(rgb) if kind != "broken image" else png_bytes(rgb)[:100])
    a, b, c, d, e, f = transform
    lines = {"bad world file": "1\n2\nthree\n", "rotated world file": f"{a}\n0.5\n0.5\n{e}\n{c}\n{f}\n"}
    if kind != "no world file":
        (folder / "ortho.pgw").write_text(lines.get(kind, f"{a}\n{d}\n{b}\n{e}\n{c + a / 2}\n{f + e / 2}\n"))
        (folder / "ortho.prj").write_text(CRS)
    return path


coordinate = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=32), st.sampled_from(["1", "x", None]),
                       st.integers(-10**6, 10**6))
json_values = st.recursive(st.none() | st.booleans() | st.integers(-5, 5000) | st.floats(width=32) | st.text(max_size=5),
                           lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=5), inner,
                                                                                      max_size=3), max_leaves=8)


def square(x: float, y: float, side: float) -> list:
    return [[[x, y], [x + side, y], [x + side, y - side], [x, y - side], [x, y]]]


@st.composite
def geometry(draw):
    """A GeoJSON geometry, well formed or not, in the orthophoto's CRS."""
    inside = (ORIGIN[0] + draw(st.floats(0, SIDE * GSD)), ORIGIN[1] - draw(st.floats(0, SIDE * GSD)))
    side = draw(st.sampled_from([0.0, 0.05, 1.0, 3.0, 200.0]))
    kind = draw(st.sampled_from(["square", "square far", "short ring", "strings", "nan", "point", "multi",
                                 "bowtie", "junk", "unknown type", "no coordinates", "empty"]))
    if kind == "square":
        return {"type": "Polygon", "coordinates": square(*inside, side)}
    return {"square far": {"type": "Polygon", "coordinates": square(0.0, 0.0, 5.0)},
            "short ring": {"type": "Polygon", "coordinates": [[list(inside), [inside[0] + 1, inside[1]]]]},
            "strings": {"type": "Polygon", "coordinates": [[["a", "b"], ["c", "d"], ["e", "f"], ["a", "b"]]]},
            "nan": {"type": "Polygon", "coordinates": [[[draw(coordinate), draw(coordinate)] for _ in range(4)]]},
            "point": {"type": "Point", "coordinates": list(inside)},
            "multi": {"type": "MultiPolygon", "coordinates": [square(*inside, side), square(inside[0] + 5, inside[1], 1)]},
            "bowtie": {"type": "Polygon", "coordinates": [[list(inside), [inside[0] + 2, inside[1] - 2],
                                                           [inside[0] + 2, inside[1]], [inside[0], inside[1] - 2],
                                                           list(inside)]]},
            "junk": draw(json_values),
            "unknown type": {"type": "Blob", "coordinates": []},
            "no coordinates": {"type": "Polygon"},
            "empty": {"type": "Polygon", "coordinates": []}}[kind]


@st.composite
def feature(draw):
    properties = draw(st.one_of(st.none(), st.dictionaries(
        st.sampled_from(["height", "min_height", "roof:height", "building:levels", "id"]),
        st.one_of(st.sampled_from([5000, 0, -5, "12 m", "tall", 12, 20, None, float("nan")]), json_values),
        max_size=4), json_values))
    kind = draw(st.sampled_from(["feature"] * 6 + ["junk"]))
    if kind == "junk":
        return draw(json_values)
    return {"type": "Feature", "id": draw(st.one_of(st.none(), st.text(max_size=8), st.integers())),
            "properties": properties, "geometry": draw(st.one_of(st.none(), geometry()))}


@st.composite
def geojson_text(draw) -> bytes:
    crs = {"type": "name", "properties": {"name": draw(st.sampled_from(["EPSG:25832", "urn:ogc:def:crs:EPSG::25832",
                                                                        "EPSG:99999", ""]))}}
    features = draw(st.one_of(st.lists(feature(), max_size=4), json_values))
    document = draw(st.sampled_from(["collection"] * 5 + ["no crs", "feature", "junk", "not json", "bom"]))
    body = {"type": "FeatureCollection", "crs": crs, "features": features}
    if document == "no crs":
        body.pop("crs")
    elif document == "feature":
        single = draw(feature())
        body = {**single, "crs": crs} if isinstance(single, dict) else {"type": "Feature", "crs": crs}
    elif document == "junk":
        body = draw(json_values)
    text = json.dumps(body, allow_nan=True).encode()
    if document == "not json":
        text = text[:draw(st.integers(0, max(len(text) - 1, 0)))]
    if document == "bom":
        text = b"\xef\xbb\xbf" + text
    return text


# ---------------------------------------------------------------- the commands

def earlier_run(path: Path, folder: bool) -> Path:
    """Files standing for an earlier run's output at ``path`` (a folder of them, or one file)."""
    if path.exists():
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    if folder:
        (path / "buildings").mkdir(parents=True)
        for name in ("block.ply", "block.las", "manifest.json", "buildings/a.ply", "buildings/a.json", "index.json"):
            (path / name).write_bytes(hashlib.sha256(name.encode()).digest() * 8)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"an earlier run's output\n")
    return path


def case_folder(root: Path) -> Path:
    folder = root / "case"
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    return folder


@st.composite
def reconstruct_case(draw, root: Path, network: bool = True):
    folder = case_folder(root)
    image = draw(image_file(folder))
    out = earlier_run(root / "earlier" / "cloud.ply", folder=False)
    argv = ["reconstruct", str(image), "--out", str(out)]
    argv += draw(options(["--points", "--steps", "--seed", "--gsd", "--eave-height", "--ridge-height", "--storeys",
                          "--sampler", "--roof", "--device"], ("--force-gsd",)))
    if draw(st.booleans()):
        argv += ["--mask", str(draw(image_file(folder, "mask")))]
    if draw(st.booleans()):
        argv += ["--mesh-out", str(folder / draw(st.sampled_from(["m.obj", "m.glb", "m.txt", "m"])))]
    if not network:  # every case refused before the network runs: an option no check takes
        argv += ["--points", "3"]
    else:
        argv += ["--points", "16", "--steps", "1", "--roof", "hip"] if draw(st.booleans()) else []
    return argv, out, [out]


@st.composite
def batch_case(draw, root: Path, network: bool = True):
    folder = case_folder(root)
    image = draw(orthophoto(folder))
    footprints = folder / "footprints.geojson"
    footprints.write_bytes(draw(geojson_text()))
    out = earlier_run(root / "earlier" / "block", folder=True)
    argv = ["batch", "--image", str(image), "--footprints", str(footprints), "--out", str(out), "--quiet",
            "--workers", "1"]
    argv += draw(options(["--points", "--seed", "--margin", "--eave-height", "--ridge-height", "--storeys",
                          "--batch-size", "--limit", "--workers", "--height-field"], ("--mesh", "--force-gsd")))
    if not network:
        argv += ["--limit", "0"]
    else:
        argv += ["--points", "16"]
    return argv, out, [out / "manifest.json", out / "block.ply"]


@st.composite
def segment_case(draw, root: Path, network: bool = True):
    folder = case_folder(root)
    image = draw(image_file(folder))
    out = earlier_run(root / "earlier" / "mask.png", folder=False)
    argv = ["segment", str(image), "--out", str(out)] + draw(options(["--device", "--checkpoint"]))
    if not network:
        argv += ["--device", "tpu"]
    return argv, out, [out]


@st.composite
def prepare_case(draw, root: Path, network: bool = True):
    """Prepare needs no network: every case may run."""
    from helpers import make_building

    folder = case_folder(root)
    source = folder / "source"
    kind = draw(st.sampled_from(["building", "building", "missing", "empty", "file", "no labels", "broken image",
                                 "broken label", "broken obj"]))
    if kind == "file":
        source.write_text("not a folder")
    elif kind == "empty":
        source.mkdir()
    elif kind != "missing":
        make_building(source, "HOUSE_A", width=draw(st.sampled_from([40, 120, 260])), height=120,
                      box=(10.0, 30.0, 10.0, 30.0) if draw(st.booleans()) else (20.0, 100.0, 20.0, 100.0))
        broken = {"no labels": source / "dt_roof_label" / "HOUSE_A.verts",
                  "broken image": source / "dt_roof_image" / "HOUSE_A.jpg",
                  "broken label": source / "dt_roof_label" / "HOUSE_A.faces",
                  "broken obj": source / "res_obj" / "HOUSE_A.obj"}.get(kind)
        if kind == "no labels":
            broken.unlink()
        elif broken is not None:
            broken.write_bytes(draw(st.sampled_from([b"", b"1,2\nx,y\n", b"\xff\xfe\x00garbage", b"v 1 2\nf 1 2 3\n"])))
    out = earlier_run(root / "earlier" / "prepared", folder=True)
    argv = ["prepare", "--source", str(source), "--out", str(out), "--quiet", "--workers", "1", "--points", "200"]
    argv += draw(options(["--points", "--size", "--workers", "--limit"], ("--strict",)))
    if not network:
        argv += ["--size", "2"]
    return argv, out, [out / "summary.json"]


CASES = {"reconstruct": reconstruct_case, "batch": batch_case, "segment": segment_case, "prepare": prepare_case}
