"""What tests share beyond fixtures: the repository's paths, the synthetic buildings of the RoofGraphDataset
layout, the tiny model's configuration, and running the engine's command line (as a subprocess)."""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import trimesh

REPO = Path(__file__).resolve().parents[1]
SHARED_DATASET = REPO.parent / "shared" / "datasets" / "RoofGraphDataset"
EXAMPLE_IMAGE = REPO / "examples" / "l_house.jpg"
EXAMPLE_MASK = REPO / "examples" / "l_house_mask.png"
TINY = dict(width=8, voxel_resolution=4, blocks=1, feature_channels=4, condition_size=56, train_points=256)


def train_then_sigterm(arguments: list, state_path: Path, launcher: tuple = (), signalled=lambda process: process.pid,
                       env: dict | None = None) -> subprocess.CompletedProcess:
    """Run ``python [LAUNCHER] -m engine ARGUMENTS`` (a training), send SIGTERM to the pid that ``signalled``
    picks from the process once the run has saved a state, and return how it ended: a stopped run must neither
    claim to be finished nor lose its state."""
    process = subprocess.Popen([sys.executable, *launcher, "-m", "engine", *map(str, arguments)], cwd=REPO,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        deadline = time.monotonic() + 300
        while not state_path.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        assert state_path.exists(), "the run saved no state in 300 s"
        os.kill(signalled(process), signal.SIGTERM)
        stdout, stderr = process.communicate(timeout=300)
    finally:
        process.kill()
    return subprocess.CompletedProcess(process.args, process.returncode, stdout, stderr)


def house_mesh(x0, x1, r0, r1, roof="gable", eave=75.0, ridge=145.0):
    """A box with a gable (ridge along x, to the walls) or hip roof, in the building frame.

    Returns (col, row, height) vertices, triangles, and the label: 2D (col, row)
    vertices and roof faces, as the dataset's annotations draw them.
    """
    rm = (r0 + r1) / 2
    inset = 0.0 if roof == "gable" else min((r1 - r0) / 2, (x1 - x0) / 2 - 1.0)
    k0, k1 = x0 + inset, x1 - inset
    v = np.array([
        [x0, r0, 0], [x1, r0, 0], [x1, r1, 0], [x0, r1, 0],            # 0-3 ground
        [x0, r0, eave], [x1, r0, eave], [x1, r1, eave], [x0, r1, eave],  # 4-7 eaves
        [k0, rm, ridge], [k1, rm, ridge],                                # 8-9 ridge
    ], dtype=np.float64)
    f = [[0, 1, 2], [0, 2, 3],                       # ground
         [0, 1, 5], [0, 5, 4], [3, 2, 6], [3, 6, 7],  # long walls
         [0, 3, 7], [0, 7, 4], [1, 2, 6], [1, 6, 5],  # short walls
         [4, 7, 8], [5, 6, 9],                        # gable ends or hips
         [4, 5, 9], [4, 9, 8], [7, 6, 9], [7, 9, 8]]  # roof slopes
    label = [(x0, r0), (x1, r0), (x1, r1), (x0, r1), (k0, rm), (k1, rm)]
    if roof == "gable":
        label_faces = [[0, 1, 5, 4], [4, 5, 2, 3]]
    else:
        label_faces = [[0, 1, 5, 4], [3, 2, 5, 4], [0, 4, 3], [1, 2, 5]]
    return v, np.array(f), np.array(label), label_faces


def make_building(source: Path, name: str, width=260, height=180, box=(60.0, 200.0, 50.0, 130.0), roof="gable",
                  eave=75.0, ridge=145.0):
    """Write one synthetic building in the RoofGraphDataset layout (OBJ Y up: vertex (col, height, -row))."""
    for part in ("dt_roof_image", "dt_roof_label", "res_obj"):
        (source / part).mkdir(parents=True, exist_ok=True)
    x0, x1, r0, r1 = box
    vertices, faces, label, label_faces = house_mesh(x0, x1, r0, r1, roof, eave, ridge)
    obj = np.stack([vertices[:, 0], vertices[:, 2], -vertices[:, 1]], axis=1)
    trimesh.Trimesh(obj, faces, process=False).export(source / "res_obj" / f"{name}.obj")
    image = np.full((height, width, 3), (70, 110, 60), np.uint8)  # BGR grass
    for face, colour in zip(label_faces, [(90, 90, 200), (60, 60, 150), (80, 80, 180), (70, 70, 160)]):
        cv2.fillPoly(image, [np.round(label[face]).astype(np.int32)], colour)
    cv2.imwrite(str(source / "dt_roof_image" / f"{name}.jpg"), image)
    (source / "dt_roof_label" / f"{name}.verts").write_text("".join(f"{x},{y}\n" for x, y in label))
    (source / "dt_roof_label" / f"{name}.faces").write_text(
        "".join(",".join(str(i) for i in face + face[:1]) + "\n" for face in label_faces))


def names_in_splits(train: int, val: int) -> list[str]:
    """Synthetic building names that the deterministic split puts in train and val, in that order."""
    from engine.data.prepare import split_of

    wanted = {"train": train, "val": val}
    names = {"train": [], "val": []}
    index = 0
    while any(len(names[k]) < wanted[k] for k in wanted):
        name = f"HOUSE_{index:03d}"
        split = split_of(name)
        if len(names[split]) < wanted[split]:
            names[split].append(name)
        index += 1
    return names["train"] + names["val"]


def run_engine_cli(*args, timeout=300):
    """``python -m engine ARGS`` in a subprocess from the repository root."""
    return subprocess.run([sys.executable, "-m", "engine", *map(str, args)], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout)
