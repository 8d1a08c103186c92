"""Import City Block's time, stage by stage: a synthetic block (GeoTIFF + GeoJSON footprints) imported
through the add-on's real operator in the bpy module (headless, synchronous as under ``--background``).

    nice -n 10 python -m bench.speed.block_import --count 43 --gsd 0.5
    nice -n 10 python -m bench.speed.block_import --count 500 --gsd 0.5 --profile 25

Prints the wall and CPU time (this process's: the add-on runs the batch with one worker, in-process) of
each stage: the roof network, the refinement's reverse process, the LoD2 solids, the batch's files, reading
them back and building the scene; the whole import; the load average before and after (the figures are
only comparable at a like load). ``--profile N`` also prints cProfile's N costliest functions (own time).
The block is drawn by examples/make_block.py in a scratch folder.
"""
from __future__ import annotations

import argparse
import contextlib
import cProfile
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "examples"))


class Stages:
    """Wall and CPU seconds spent in wrapped functions, by stage name."""

    def __init__(self):
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self.calls: dict[str, int] = {}

    def wrap(self, owner, attribute: str, stage: str) -> None:
        function = getattr(owner, attribute)

        def timed(*args, **kwargs):
            wall, cpu = time.perf_counter(), time.process_time()
            try:
                return function(*args, **kwargs)
            finally:
                self.wall[stage] = self.wall.get(stage, 0.0) + time.perf_counter() - wall
                self.cpu[stage] = self.cpu.get(stage, 0.0) + time.process_time() - cpu
                self.calls[stage] = self.calls.get(stage, 0) + 1

        setattr(owner, attribute, timed)


def load() -> str:
    return " ".join(f"{value:.2f}" for value in os.getloadavg())


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=43, help="buildings in the block")
    parser.add_argument("--gsd", type=float, default=0.5, help="the orthophoto's metres per pixel")
    parser.add_argument("--geometry", choices=("SOLID", "CLOUD", "BOTH"), default="SOLID")
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--profile", type=int, default=0, metavar="N", help="print cProfile's N costliest functions")
    args = parser.parse_args(argv)

    from make_block import make_block

    import bpy

    from bench.figures.render_scene import registered_addon

    scratch = Path(tempfile.mkdtemp(prefix="aim2pc_block_import_"))
    block = make_block(scratch / "input", count=args.count, gsd=args.gsd)
    with registered_addon() as aim2pc_addon:
        from aim2pc_addon.block import operators

        from engine import pipeline
        from engine.batch import buildings, run

        stages = Stages()
        stages.wrap(pipeline, "read_roofs", "roof network")
        stages.wrap(pipeline.ReconstructionPipeline, "sample", "refinement (reverse process)")
        stages.wrap(buildings, "block_solid", "LoD2 solids")
        stages.wrap(buildings, "write_building", "building files")
        stages.wrap(run, "write_block", "block files")
        stages.wrap(operators, "load_block", "read back")
        stages.wrap(operators.scene_builder, "build_block", "scene")
        profiler = cProfile.Profile() if args.profile else None
        print(f"load average before: {load()}")
        wall, cpu = time.perf_counter(), time.process_time()
        with profiler if profiler is not None else contextlib.nullcontext():
            result = bpy.ops.aim2pc.import_block(image=block["tif"], footprints=block["geojson"],
                                                 directory=str(scratch / "out"), points=args.points,
                                                 geometry=args.geometry)
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
        print(f"load average after: {load()}")
        print(f"{sorted(result)}: {aim2pc_addon.common.jobs.status.text}")
    print(f"{args.count} buildings, {args.gsd} m/px, {args.geometry}, {args.points} points, "
          f"torch threads {__import__('torch').get_num_threads()}")
    print(f"{'stage':<30} {'calls':>6} {'wall s':>8} {'CPU s':>8}")
    for stage in stages.wall:
        print(f"{stage:<30} {stages.calls[stage]:>6} {stages.wall[stage]:>8.2f} {stages.cpu[stage]:>8.2f}")
    print(f"{'import (whole)':<30} {1:>6} {wall:>8.2f} {cpu:>8.2f}")
    if profiler is not None:
        pstats.Stats(profiler).sort_stats("tottime").print_stats(args.profile)
    return 0


if __name__ == "__main__":
    sys.exit(main())
