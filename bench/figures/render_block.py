"""Import a city block with the add-on's Import City Block operator (headless) and render it with Cycles.

    python examples/make_block.py                      # examples/block/block.tif + block.geojson
    python -m bench.figures.render_block --image examples/block/block.tif --footprints examples/block/block.geojson \\
        --out docs/block_lod2.jpg

It registers the add-on from this repository with the bpy module, calls
``bpy.ops.aim2pc.import_block`` exactly as a ``blender --background`` script
would (LoD2 solids with the orthophoto on their roofs unless ``--geometry``
says otherwise), prints how long the import took, adds an oblique camera over
the block and renders (Cycles on the CPU) under the add-on's own sun and sky.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path


from bench.figures.render_scene import add_bench_camera, add_render_arguments, registered_addon, render_cycles


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image", required=True)
    parser.add_argument("--footprints", required=True)
    parser.add_argument("--directory", help="the batch's output folder (default: a scratch folder)")
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--geometry", choices=("SOLID", "CLOUD", "BOTH"), default="SOLID")
    add_render_arguments(parser, width=640, height=400, out="block.png")
    args = parser.parse_args(argv)

    import bpy

    with registered_addon() as aim2pc_addon:
        scene = bpy.context.scene
        started = time.monotonic()
        directory = args.directory or tempfile.mkdtemp(prefix="aim2pc_block_")
        result = bpy.ops.aim2pc.import_block(image=str(Path(args.image).resolve()),
                                             footprints=str(Path(args.footprints).resolve()),
                                             directory=str(Path(directory).resolve()), points=args.points,
                                             geometry=args.geometry)
        print(f"imported in {time.monotonic() - started:.1f} s ({sorted(result)}): {aim2pc_addon.common.jobs.status.text}")
        print(f"scene georeference: SRID {scene.get('SRID')}, crs x {scene.get('crs x')}, crs y {scene.get('crs y')}")
        collection = next(c for c in scene.collection.children if c.name.startswith("Block"))
        plane = next(o for o in collection.objects if o.name.endswith("orthophoto"))

        size = max(plane.dimensions.x, plane.dimensions.y)
        centre = plane.matrix_world @ plane.data.vertices[0].co
        target = (centre.x + plane.dimensions.x / 2, centre.y - plane.dimensions.y / 2, 2.0)
        add_bench_camera(scene, target, lens=35.0, clip_end=20.0 * size, azimuth_deg=25.0, elevation_deg=40.0,
                         distance=1.05 * size, resolution=(args.width, args.height))
        render_cycles(scene, args.samples, args.out, args.blend)
    return 0


if __name__ == "__main__":
    sys.exit(main())
