"""Dataset preparation: the RoofGraphDataset turned into training samples (``python -m engine prepare``).

Per building NAME of the source layout (dt_roof_image/NAME.jpg,
dt_roof_label/NAME.verts/.faces, res_obj/NAME.obj) it writes
OUT/buildings/NAME.npz with

- ``image`` uint8 (S, S, 3): the crop letterboxed to S (padded, not stretched);
- ``letterbox`` int [width, height] of the source crop (engine.core.camera.Letterbox);
- ``mask`` bool (S, S): the union of the label's roof faces, letterboxed;
- ``sobel`` float16 (S, S): engine.core.imaging.masked_sobel of image and mask;
- ``points`` float32 (N, 3): N points sampled uniformly by area from the
  mesh, in the building frame (x, y, z) = (X_obj, Z_obj, Y_obj), normalised;
  ``centroid`` (3,) and ``radius`` (source pixels per normalised unit) undo it;
- ``prior_centroid``, ``prior_radius``, ``camera_rule``: the frame and camera of
  engine.roof.prior.BuildingPrior of the mask, all inference can know, which
  training uses (CONVENTIONS.md, "Inference has no ground truth");
- ``camera_orthographic``, ``camera_perspective``: the cameras fitted to the
  ground truth by engine.nets.camera_fit (Algorithm 1), kept to measure the camera
  model, not to train on;
- ``roof_height`` float16 (S, S): the true height per letterboxed pixel, in
  source pixels (0 off the building), from a top-down z-buffer of the mesh
  that keeps the highest face (engine.roof.truth), and ``roof_downhill``
  float16 (S, S, 2): that face's downhill direction (d column, d row), zero
  where flat: the roof network's targets (layout version 2);

plus a small OUT/buildings/NAME.json of the same building's index entry, and
OUT/index.json, OUT/split.json and OUT/summary.json. Every file is written
atomically. A re-run skips buildings whose npz exists (resume), and upgrades
an npz of layout version 1 in place by adding the version-2 rasters. A building
that cannot be used is skipped with a one-line reason; --strict makes any
skip fail the run.

Cameras always live in engine.core.camera's IMAGE_SIZE-pixel image; ``--size``
sets the stored resolution only.
"""
from __future__ import annotations

import hashlib
import json
import multiprocessing
import os
import time
from pathlib import Path

import numpy as np

from ..core.camera import CAMERA_MODELS, IMAGE_SIZE, Letterbox, frame_camera
from ..errors import EngineError
from ..core.files import atomic_path
from ..settings import PREPARED_POINTS as DEFAULT_POINTS, PrepareSettings

INDEX_VERSION = 2
# Keys each version added; an npz that lacks a later version's keys is upgraded in place by a re-run.
VERSION_KEYS = {2: ("roof_height", "roof_downhill")}
HISTOGRAM_EDGES = [0.0, 0.5, 0.7, 0.8, 0.85, 0.9, 0.93, 0.95, 0.97, 0.98, 0.99, 1.0]
LAYOUT = ("dt_roof_image", "dt_roof_label", "res_obj")


# ---------------------------------------------------------------- small helpers

def split_of(name: str) -> str:
    """The deterministic split of a building: one in ten by SHA-1 of its name goes to "val"."""
    return "val" if int(hashlib.sha1(name.encode()).hexdigest()[:8], 16) % 10 == 0 else "train"


def seed_of(name: str) -> int:
    """The deterministic sampling seed of a building, from its name."""
    return int(hashlib.sha1(name.encode()).hexdigest()[8:16], 16)


def write_json_atomic(path, data) -> None:
    with atomic_path(path) as temporary:
        temporary.write_text(json.dumps(data, indent=1))


def savez_atomic(path, **arrays) -> None:
    with atomic_path(path) as temporary, open(temporary, "wb") as handle:
        np.savez_compressed(handle, **arrays)


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split()) or type(error).__name__
    if not isinstance(error, EngineError):
        text = f"{type(error).__name__}: {text}"
    return text[:300]


# ---------------------------------------------------------------- reading one building

def read_label(verts_path: Path, faces_path: Path):
    """Label vertices (V, 2) (x, y pixels) and faces (lists of >= 3 distinct in-range vertex ids)."""
    for path in (verts_path, faces_path):
        if not path.is_file():
            raise EngineError(f"label file missing: {path.name}")
    try:
        rows = [line.replace(",", " ").split() for line in verts_path.read_text().splitlines() if line.strip()]
        vertices = np.array([[float(a), float(b)] for a, b, *_ in rows], dtype=np.float64)
        faces_raw = [[int(v) for v in line.replace(",", " ").split()]
                     for line in faces_path.read_text().splitlines() if line.strip()]
    except (ValueError, UnicodeDecodeError) as error:
        raise EngineError(f"unreadable label {verts_path.stem}: {_one_line(error)}") from None
    if len(vertices) < 3 or not np.all(np.isfinite(vertices)):
        raise EngineError(f"label {verts_path.stem} has fewer than 3 usable vertices")
    faces = []
    for face in faces_raw:
        if face and face[0] == face[-1]:
            face = face[:-1]
        if any(v < 0 or v >= len(vertices) for v in face):
            raise EngineError(f"label {faces_path.name} names vertex ids outside 0..{len(vertices) - 1}")
        if len(set(face)) >= 3:
            faces.append(face)
    if not faces:
        raise EngineError(f"label {faces_path.name} has no face with 3 or more distinct vertices")
    return vertices, faces


def sample_mesh(path: Path, count: int, seed: int) -> np.ndarray:
    """``count`` points sampled uniformly by area from the OBJ, in the building frame (X, Z, Y)."""
    import trimesh

    if not path.is_file():
        raise EngineError(f"mesh missing: {path.name}")
    try:
        mesh = trimesh.load(str(path), process=False, force="mesh")
    except Exception as error:  # trimesh raises many types for broken files
        raise EngineError(f"unreadable mesh {path.name}: {_one_line(error)}") from None
    faces = getattr(mesh, "faces", None)
    if faces is None or len(faces) == 0:
        raise EngineError(f"mesh {path.name} has no faces")
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    if not np.all(np.isfinite(vertices)):
        raise EngineError(f"mesh {path.name} has non-finite vertices")
    area = float(mesh.area)
    if not np.isfinite(area) or area <= 0:
        raise EngineError(f"mesh {path.name} is degenerate (zero surface area)")
    samples, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    samples = np.asarray(samples, dtype=np.float64)
    # OBJ (X, Y, Z), Y up, sits over pixel (X, -Z): building frame x = X, y = -row = Z, z = Y.
    building = np.stack([samples[:, 0], samples[:, 2], samples[:, 1]], axis=1)
    extent = np.ptp(building, axis=0)
    if extent[0] <= 0 or extent[1] <= 0:
        raise EngineError(f"mesh {path.name} is degenerate (no footprint)")
    return building


def prepare_building(source: Path, name: str, points: int = DEFAULT_POINTS, size: int = IMAGE_SIZE):
    """Arrays and index entry of one building; raises EngineError (or anything) when it cannot be used."""
    from .synthetic import generated_inputs, generated_levels
    from ..nets.camera_fit import fit_camera
    from ..core.imaging import letterbox_image, letterbox_mask, masked_sobel, read_image
    from ..core.masks import check_mask, polygon_mask
    from ..roof.prior import BuildingPrior, normalise

    source = Path(source)
    image = read_image(source / "dt_roof_image" / f"{name}.jpg")
    height, width = image.shape[:2]
    vertices, faces = read_label(source / "dt_roof_label" / f"{name}.verts",
                                 source / "dt_roof_label" / f"{name}.faces")
    # A generated building (aim2pc_addon.datagen) brings its rendered mask and Blender-sampled points.
    rendered_mask, sampled_points = generated_inputs(source, name, (height, width), points)
    mask = polygon_mask(vertices, faces, (height, width)) if rendered_mask is None else rendered_mask
    check_mask(mask, f"of label {name}")
    square, box = letterbox_image(image, size)
    square_mask = letterbox_mask(mask, size)
    if square_mask.sum() < 4:
        raise EngineError(f"label {name} covers almost nothing once letterboxed to {size} px")
    sobel = masked_sobel(square, square_mask)

    building = sample_mesh(source / "res_obj" / f"{name}.obj", points, seed_of(name)) if sampled_points is None \
        else sampled_points
    centroid, radius, normalised = normalise(building)

    # Built from the letterboxed mask, as inference does (engine.roof.prior.BuildingPrior).
    prior = BuildingPrior(square_mask, box, count=points)

    camera_box = Letterbox(width=width, height=height, size=IMAGE_SIZE)  # the camera's own image
    fits = {}
    ortho = fit_camera(normalised, square_mask, "orthographic", initial=frame_camera(camera_box, centroid, radius))
    fits["orthographic"] = ortho
    start = ortho.translation + np.array([0.0, 0.0, max(float(normalised[:, 2].max()), 0.0)])
    fits["perspective"] = fit_camera(normalised, square_mask, "perspective", initial=start)

    arrays = {
        "image": square.astype(np.uint8),
        "mask": square_mask.astype(bool),
        "sobel": sobel.astype(np.float16),
        "points": normalised.astype(np.float32),
        "centroid": np.asarray(centroid, dtype=np.float64),
        "radius": np.float64(radius),
        "letterbox": np.array([box.width, box.height], dtype=np.int64),
        "prior_centroid": np.asarray(prior.centroid, dtype=np.float64),
        "prior_radius": np.float64(prior.radius),
        # prior.camera itself when size == IMAGE_SIZE; otherwise the same frame in the camera's own image.
        "camera_rule": frame_camera(camera_box, prior.centroid, prior.radius),
    }
    for model in CAMERA_MODELS:
        arrays[f"camera_{model}"] = np.asarray(fits[model].translation, dtype=np.float64)
    arrays.update(roof_rasters(source, name, box))
    levels = generated_levels(source, name)
    if levels is not None:
        arrays["roof_levels"] = levels
    entry = {
        "name": name,
        "split": split_of(name),
        "width": int(width),
        "height": int(height),
        "radius": float(radius),
        "prior_radius": float(prior.radius),
        "cameras": {model: {"translation": [float(v) for v in fits[model].translation],
                            "bbox_iou": float(fits[model].bbox_iou),
                            "mask_iou": float(fits[model].mask_iou),
                            "passed": bool(fits[model].passed),
                            "iterations": int(fits[model].iterations)}
                    for model in CAMERA_MODELS},
    }
    return arrays, entry


def roof_rasters(source: Path, name: str, letterbox) -> dict:
    """The version-2 arrays of a building: its true roof height and downhill direction per letterboxed pixel."""
    from ..roof.truth import mesh_roof_field

    height, downhill = mesh_roof_field(Path(source) / "res_obj" / f"{name}.obj", letterbox)
    return {"roof_height": height.astype(np.float16), "roof_downhill": downhill.astype(np.float16)}


def upgrade_building(source: Path, npz: Path, name: str) -> None:
    """Add the arrays of later layout versions to an existing npz (atomically), keeping all it has."""
    with np.load(npz) as data:
        arrays = {key: data[key] for key in data.files}
    box = Letterbox(width=int(arrays["letterbox"][0]), height=int(arrays["letterbox"][1]),
                    size=arrays["image"].shape[0])
    arrays.update(roof_rasters(source, name, box))
    savez_atomic(npz, **arrays)


# ---------------------------------------------------------------- the run

def find_buildings(source: Path) -> list[str]:
    """Building names of a RoofGraphDataset-layout folder, or an EngineError saying what is wrong."""
    source = Path(source)
    if not source.is_dir():
        raise EngineError(f"source folder not found: {source} (give the RoofGraphDataset folder)")
    missing = [part for part in LAYOUT if not (source / part).is_dir()]
    if missing:
        raise EngineError(f"{source} is not in the RoofGraphDataset layout: no {', '.join(f'{m}/' for m in missing)} "
                          f"(it needs {', '.join(f'{p}/' for p in LAYOUT)})")
    names = {p.stem for p in (source / "dt_roof_image").glob("*.jpg")}
    names |= {p.stem for p in (source / "dt_roof_label").glob("*.verts")}
    if not names:
        raise EngineError(f"{source} holds no buildings: dt_roof_image/ has no .jpg and dt_roof_label/ no .verts")
    return sorted(names)


def _work(task):
    """Worker: prepare (or upgrade) and write one building. Returns ("done"|"skipped", name, entry or reason)."""
    source, out, name, points, size, resumed = task
    npz = Path(out) / "buildings" / f"{name}.npz"
    try:
        if resumed is not None:
            upgrade_building(Path(source), npz, name)
            return "done", name, resumed
        arrays, entry = prepare_building(Path(source), name, points, size)
        # The json first, the npz last: an existing npz always has its json.
        write_json_atomic(npz.with_suffix(".json"), entry)
        savez_atomic(npz, **arrays)
        return "done", name, entry
    except Exception as error:  # any failure skips this building only
        return "skipped", name, _one_line(error)


def _init_worker():
    import torch

    torch.set_num_threads(1)


def _resumed_entry(npz: Path, name: str, points: int, size: int):
    """The index entry of an already written building (None when it must be redone) and whether its
    npz has the current layout (False: upgrade it)."""
    sidecar = npz.with_suffix(".json")
    try:
        entry = json.loads(sidecar.read_text())
        with np.load(npz) as data:
            if data["points"].shape != (points, 3) or data["image"].shape[:2] != (size, size):
                return None, False
            current = all(key in data.files for keys in VERSION_KEYS.values() for key in keys)
        if entry.get("name") == name:
            return entry, current
    except (OSError, ValueError, KeyError):
        pass
    return None, False


def _camera_summary(entries: list[dict], model: str) -> dict:
    bbox = np.array([e["cameras"][model]["bbox_iou"] for e in entries], dtype=np.float64)
    mask = np.array([e["cameras"][model]["mask_iou"] for e in entries], dtype=np.float64)

    def hist(values):
        return np.histogram(np.clip(values, 0.0, 1.0), bins=HISTOGRAM_EDGES)[0].tolist() if len(values) else \
            [0] * (len(HISTOGRAM_EDGES) - 1)

    def quantiles(values):
        if not len(values):
            return {}
        return {f"p{q}": float(np.percentile(values, q)) for q in (5, 25, 50, 75, 95)}

    return {
        "passed": int(sum(e["cameras"][model]["passed"] for e in entries)),
        "mean_bbox_iou": float(bbox.mean()) if len(bbox) else float("nan"),
        "mean_mask_iou": float(mask.mean()) if len(mask) else float("nan"),
        "bbox_iou_quantiles": quantiles(bbox),
        "mask_iou_quantiles": quantiles(mask),
        "histogram": {"edges": HISTOGRAM_EDGES, "bbox_iou": hist(bbox), "mask_iou": hist(mask)},
    }


def prepare_dataset(source, out, points: int = DEFAULT_POINTS, size: int = IMAGE_SIZE, workers=None,
                    limit=None, strict: bool = False, progress=None) -> dict:
    """Prepare (or resume preparing) ``source`` into ``out``; returns the summary written to summary.json.

    ``strict`` does not change what is written; it is recorded in the summary
    and the command line turns any skip into a non-zero exit code. ``progress(done, total, skipped)``, if
    given, hears of every building (``skipped``: None, or the line saying why that one was skipped).
    """
    started = time.time()
    source, out = Path(source), Path(out)
    PrepareSettings(points=points, size=size, workers=workers, limit=limit, strict=strict)  # checks them
    names = find_buildings(source)
    if limit is not None:
        names = names[:limit]
    buildings = out / "buildings"
    try:
        buildings.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise EngineError(f"cannot create output folder {out}: {_one_line(error)}") from None
    for stale in buildings.glob(".*.tmp"):  # left by an interrupted run
        stale.unlink(missing_ok=True)

    entries: dict[str, dict] = {}
    skipped: list[dict] = []
    tasks = []
    for name in names:
        npz = buildings / f"{name}.npz"
        entry, current = _resumed_entry(npz, name, points, size) if npz.is_file() else (None, False)
        if entry is not None and current:
            entries[name] = entry
        else:
            tasks.append((str(source), str(out), name, points, size, entry))
    resumed = len(entries)

    workers = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
    workers = min(workers, max(1, len(tasks)))
    if progress:
        progress(0, len(tasks), None)

    def collect(result):
        status, name, payload = result
        if status == "done":
            entries[name] = payload
        else:
            skipped.append({"name": name, "reason": payload})
        if progress:
            progress(len(entries) - resumed + len(skipped), len(tasks),
                     None if status == "done" else f"skipped {name}: {payload}")

    if tasks:
        if workers == 1:
            for task in tasks:
                collect(_work(task))
        else:
            # spawn: forking a process that has used torch's thread pools can deadlock the children.
            context = multiprocessing.get_context("spawn")
            with context.Pool(workers, initializer=_init_worker) as pool:
                for result in pool.imap_unordered(_work, tasks, chunksize=4):
                    collect(result)

    ordered = [entries[name] for name in sorted(entries)]
    skipped.sort(key=lambda item: item["name"])
    write_json_atomic(out / "index.json", {"version": INDEX_VERSION, "points": points, "size": size,
                                           "source": str(source), "buildings": ordered})
    write_json_atomic(out / "split.json", {"train": [e["name"] for e in ordered if e["split"] == "train"],
                                           "val": [e["name"] for e in ordered if e["split"] == "val"]})
    summary = {
        "prepared": len(ordered),
        "written": len(ordered) - resumed,
        "resumed": resumed,
        "skipped": skipped,
        "train": sum(e["split"] == "train" for e in ordered),
        "val": sum(e["split"] == "val" for e in ordered),
        "points": points,
        "size": size,
        "strict": bool(strict),
        "pass_bbox_iou": 0.93,
        "cameras": {model: _camera_summary(ordered, model) for model in CAMERA_MODELS},
        "seconds": round(time.time() - started, 2),
    }
    write_json_atomic(out / "summary.json", summary)
    return summary
