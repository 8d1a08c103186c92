"""Batch speed on a synthetic city block: buildings per second in one process and under 2-process torchrun,
and the time to import a block into Blender (the bpy module, headless).

    nice -n 19 python -m bench.speed.block_speed --count 100 --points 10000 --blender-count 500
    python -m bench.speed.block_speed --count 100 --workers 2 --sun-elevation 40 --skip-torchrun --blender-count 0
    python -m bench.speed.block_speed --count 100 --ndsm --skip-torchrun --blender-count 0

Each figure is printed with its setting. On a machine that other work shares, the figures are lower
bounds. The blocks are drawn by examples/make_block.py in a scratch folder; with ``--ndsm``, batch reads the
block's heights and roofs from an nDSM drawn from its houses (:func:`drawn_ndsm`).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "examples"))


NDSM_CELL_M = 0.5


def drawn_ndsm(block: dict, path: Path) -> Path:
    """An nDSM (NDSM_CELL_M cells) of the block: each house a hip roof rising at 45 degrees from a 3 m eave to a
    top 3 m higher."""
    import cv2
    import rasterio
    from shapely.geometry import Polygon

    from engine.geo.footprints import rasterise
    from engine.geo.orthophoto import read_orthophoto
    from make_block import CRS, ORIGIN

    photo = read_orthophoto(block["tif"])
    shape = tuple(int(round(n * photo.gsd / NDSM_CELL_M)) for n in photo.rgb.shape[:2])
    ndsm = np.zeros(shape, np.float32)

    def to_cells(xy):
        return np.column_stack([(xy[:, 0] - ORIGIN[0]) / NDSM_CELL_M, (ORIGIN[1] - xy[:, 1]) / NDSM_CELL_M])

    for house in block["houses"]:
        inside = rasterise(Polygon(house["outline"]), to_cells, (0, 0), shape)
        rise = cv2.distanceTransform(np.pad(inside.astype(np.uint8), 1), cv2.DIST_L2, 5)[1:-1, 1:-1] * NDSM_CELL_M
        ndsm[inside] = np.minimum(3.0 + rise, 6.0)[inside]
    with rasterio.open(path, "w", driver="GTiff", width=shape[1], height=shape[0], count=1, dtype="float32", crs=CRS,
                       transform=rasterio.Affine(NDSM_CELL_M, 0, ORIGIN[0], 0, -NDSM_CELL_M, ORIGIN[1])) as out:
        out.write(ndsm, 1)
    return path


def batch(block: dict, out: Path, points: int, torchrun: bool, extra=()) -> dict:
    command = ["-m", "engine", "batch", "--image", block["tif"], "--footprints", block["geojson"], "--out", str(out),
               "--points", str(points), "--quiet", *extra]
    if torchrun:
        command = ["-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"] + command
    env = dict(os.environ, OMP_NUM_THREADS="1") if torchrun else dict(os.environ)
    started = time.monotonic()
    subprocess.run([sys.executable, *command], cwd=REPO, env=env, check=True)
    wall = time.monotonic() - started
    manifest = json.loads((out / "manifest.json").read_text())
    return {"wall_s": wall, "done": manifest["done"], "engine_s": manifest["seconds"]}


BLENDER_IMPORT = """
import sys, time, json
sys.path.insert(0, {repo!r})
import bpy
import aim2pc_addon
bpy.ops.wm.read_factory_settings(use_empty=True)
aim2pc_addon.register()
started = time.monotonic()
result = bpy.ops.aim2pc.import_block(image={tif!r}, footprints={geojson!r}, directory={out!r}, points={points})
seconds = time.monotonic() - started
objects = len(bpy.data.objects)
print(json.dumps({{"result": sorted(result), "seconds": seconds, "objects": objects,
                  "status": aim2pc_addon.common.jobs.status.text}}))
"""


def network_only(block: dict, points: int, batch_size: int = 8) -> float:
    """Buildings per second through the network alone (one thread, the block's first crops, one batch)."""
    import torch

    from engine.batch import Settings
    from engine.batch.buildings import reconstruct
    from engine.batch.plan import BuildingPlan, cut, plan_building
    from engine.geo.footprints import read_footprints
    from engine.geo.orthophoto import read_orthophoto
    from engine.pipeline import ReconstructionPipeline

    torch.set_num_threads(1)
    photo = read_orthophoto(block["tif"])
    settings = Settings(points=points)
    plans = [plan for plan in (plan_building(f, i, photo, settings) for i, f in
                               enumerate(read_footprints(block["geojson"], photo.crs)[:batch_size]))
             if isinstance(plan, BuildingPlan)]
    pixels = [cut(plan, photo) for plan in plans]
    pipeline = ReconstructionPipeline.from_checkpoints()
    reconstruct(pipeline, pixels[:1], points, 0)  # warm up
    started = time.monotonic()
    reconstruct(pipeline, pixels, points, 0)
    return len(pixels) / (time.monotonic() - started)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100, help="buildings in the batch block")
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--blender-count", type=int, default=500, help="buildings in the Blender import (0: skip)")
    parser.add_argument("--skip-torchrun", action="store_true")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), help="batch's --workers (all cores)")
    parser.add_argument("--sun-elevation", type=float, help="batch's --sun-elevation: heights read from the image")
    parser.add_argument("--ndsm", action="store_true", help="batch's --ndsm with a drawn nDSM of the block: heights "
                                                             "and roofs from a surface model")
    args = parser.parse_args()
    extra = ["--workers", str(args.workers)] + (["--sun-elevation", str(args.sun_elevation)] if args.sun_elevation
                                                 else [])
    from make_block import make_block

    scratch = Path(tempfile.mkdtemp(prefix="aim2pc_block_bench_"))
    block = make_block(scratch / "block", count=args.count)
    if args.ndsm:
        extra += ["--ndsm", str(drawn_ndsm(block, scratch / "ndsm.tif"))]
    print(f"network only, 1 thread, batches of 8 at {args.points} points: "
          f"{network_only(block, args.points):.2f} buildings/s")
    one = batch(block, scratch / "one", args.points, torchrun=False, extra=extra)
    print(f"batch, 1 process ({args.workers} workers, {' '.join(extra[2:]) or 'no sun'}): {one['done']} buildings at "
          f"{args.points} points in "
          f"{one['wall_s']:.1f} s wall ({one['done'] / one['wall_s']:.2f} buildings/s; "
          f"{one['done'] / one['engine_s']:.2f} buildings/s after start-up)")
    if not args.skip_torchrun:
        two = batch(block, scratch / "two", args.points, torchrun=True)
        print(f"batch, torchrun 2 processes: {two['done']} buildings in {two['wall_s']:.1f} s wall "
              f"({two['done'] / two['wall_s']:.2f} buildings/s; {two['done'] / two['engine_s']:.2f} after start-up)")
    if args.blender_count:
        big = make_block(scratch / "big", count=args.blender_count)
        script = BLENDER_IMPORT.format(repo=str(REPO), tif=big["tif"], geojson=big["geojson"],
                                       out=str(scratch / "blender"), points=args.points)
        started = time.monotonic()
        done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
        wall = time.monotonic() - started
        report = json.loads(done.stdout.strip().splitlines()[-1])
        print(f"Blender import of {args.blender_count} buildings at {args.points} points: {report['seconds']:.1f} s "
              f"in the operator, {wall:.1f} s with Blender's start ({report['result']}, {report['objects']} objects: "
              f"{report['status']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
