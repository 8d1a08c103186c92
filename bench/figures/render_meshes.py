"""Cycles renders of buildings as LoD2 solids beside their photos, one row per building, in one PNG.

    nice -n 19 python -m bench.figures.render_meshes --names NAME1 NAME2 NAME3 NAME4 --out docs/mesh_gallery.png

Each building is reconstructed with the default model and meshed by the
add-on exactly as "Mesh the Result" does (``bench/figures/render_scene.py --roofgraph
NAME --mesh``, in its own process), then rendered from an oblique camera;
its RoofGraphDataset photo goes on the left. Without ``--names`` it takes the
first buildings of the prepared dataset's validation split.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
ROOFGRAPH = REPO.parent / "shared" / "datasets" / "RoofGraphDataset"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--names", nargs="*")
    parser.add_argument("--data", default=str(REPO / "data" / "roofgraph"), help="prepared dataset (for --names)")
    parser.add_argument("--count", type=int, default=4)
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--height", type=int, default=240, help="row height in pixels")
    parser.add_argument("--out", default="mesh_gallery.png")
    args = parser.parse_args(argv)

    import cv2

    names = args.names
    if not names:
        index = json.loads((Path(args.data) / "index.json").read_text())
        names = [entry["name"] for entry in index["buildings"] if entry["split"] == "val"][:args.count]
    scratch = Path(tempfile.mkdtemp(prefix="aim2pc_gallery_"))
    rows = []
    for name in names:
        render = scratch / f"{name}.png"
        subprocess.run([sys.executable, str(REPO / "bench" / "render_scene.py"), "--roofgraph", name, "--mesh",
                        "--samples", str(args.samples), "--width", str(args.height * 4 // 3),
                        "--height", str(args.height), "--out", str(render)], check=True)
        photo = cv2.imread(str(ROOFGRAPH / "dt_roof_image" / f"{name}.jpg"))
        scale = args.height / photo.shape[0]
        photo = cv2.resize(photo, (max(1, round(photo.shape[1] * scale)), args.height), interpolation=cv2.INTER_AREA)
        rows.append((photo, cv2.imread(str(render))))
    photo_width = max(photo.shape[1] for photo, _ in rows)
    lines = []
    for photo, render in rows:
        padded = np.full((args.height, photo_width, 3), 255, np.uint8)
        padded[:, :photo.shape[1]] = photo
        lines.append(np.hstack([padded, np.full((args.height, 8, 3), 255, np.uint8), render]))
    gallery = np.vstack([np.vstack([line, np.full((8, line.shape[1], 3), 255, np.uint8)]) for line in lines])[:-8]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out), gallery)
    print(f"wrote {args.out}: {', '.join(names)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
