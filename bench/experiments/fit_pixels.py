"""How fine the roof planes' fitting grid of a small footprint must be: flat solids and solid time per FIT_PIXELS.

    python -m bench.experiments.fit_pixels --count 100 --gsd 0.5 --fit-pixels 5000 3000 2000 1000 0

Draws a block of hip-roofed houses (examples/make_block.py, seed 0), reconstructs it once as ``batch`` does
(its plans, cut pixels and one pipeline call per batch of 8, the default heights), then builds every building's
LoD2 solid (``engine.batch.writers.block_solid``) with each ``engine.lod2.solid.FIT_PIXELS`` asked (0: no
finer grid) and prints how many are flat (a roof rising less than 0.3 m above its walls) and the CPU seconds
a solid takes.

Measured (2026-12-25, 100 houses at 0.5 m/px): 5000, 3000, 2000, 1000 and 600 all left none flat, at 370, 230,
226, 143 and 131 ms a solid; 0 left 57 flat at 44 ms. FIT_PIXELS stays 5000 all the same: an L-shaped hip house
of tests/test_building_mesh.py (360 pixels) keeps its 6 planes at 5000 but falls back flat at 1500 to 3000 and
loses a plane at 600 and 1000, so the drawn block's rectangles alone do not choose it.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
FLAT_RISE_M = 0.3


def reconstructed(count: int, gsd: float):
    """(buildings, clouds, roof rasters, transform) of a drawn block, as batch's workers have them."""
    import torch

    sys.path.insert(0, str(REPO / "examples"))
    from make_block import make_block

    from engine.batch import Settings
    from engine.batch.buildings import Building, reconstruct
    from engine.batch.cues import building_heights_read
    from engine.batch.plan import BuildingPlan, cut, plan_building
    from engine.geo.footprints import read_footprints
    from engine.geo.orthophoto import read_orthophoto
    from engine.pipeline import ReconstructionPipeline

    torch.set_num_threads(1)
    block = make_block(Path(tempfile.mkdtemp(prefix="aim2pc_fit_pixels_")), count=count, gsd=gsd)
    photo, settings = read_orthophoto(block["tif"]), Settings()
    plans = [plan for plan in (plan_building(f, i, photo, settings) for i, f in
                               enumerate(read_footprints(block["geojson"], photo.crs)))
             if isinstance(plan, BuildingPlan)]
    pixels = [cut(plan, photo) for plan in plans]
    pipeline = ReconstructionPipeline.from_pretrained()
    results = []
    for start in range(0, len(pixels), settings.batch_size):
        results += reconstruct(pipeline, pixels[start:start + settings.batch_size], settings.points, 0)
    buildings = [Building(plan.id, plan.crop[:2], item.mask, building_heights_read(plan, item, photo.gsd, settings,
                                                                                  None), plan.centroid, None)
                 for plan, item in zip(plans, pixels)]
    return buildings, [result[0] for result in results], [result[1] for result in results], photo.transform


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=100)
    parser.add_argument("--gsd", type=float, default=0.5)
    parser.add_argument("--fit-pixels", type=int, nargs="+", default=[5000, 3000, 2000, 1000, 0])
    args = parser.parse_args(argv)

    from engine.batch.writers import block_solid
    from engine.lod2 import solid as solids

    buildings, clouds, roofs, transform = reconstructed(args.count, args.gsd)
    for fit_pixels in args.fit_pixels:
        solids.FIT_PIXELS = fit_pixels
        started, flat = time.process_time(), 0
        for building, cloud, roof in zip(buildings, clouds, roofs):
            solid = block_solid(building, cloud, roof, transform, (0.0, 0.0))
            _, eave, top = solids.solid_heights(solid)
            flat += top - eave < FLAT_RISE_M
        seconds = (time.process_time() - started) / len(buildings)
        print(f"FIT_PIXELS {fit_pixels:5d}: {flat} of {len(buildings)} solids flat, {seconds * 1000:.0f} ms CPU a solid "
              f"({args.gsd} m/px)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
