"""Import a city block with the add-on's Import City Block operator (headless) and render it with Cycles.

    python examples/make_block.py                      # examples/block/block.tif + block.geojson
    python bench/render_block.py --image examples/block/block.tif --footprints examples/block/block.geojson \\
        --out docs/block.png

It registers the add-on from this repository with the bpy module, calls
``bpy.ops.aim2pc.import_block`` exactly as a ``blender --background`` script
would, adds a sun, a sky and an oblique camera over the block and renders.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from render_scene import add_sky_and_sun, look_at, render_cycles  # noqa: E402


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image", required=True)
    parser.add_argument("--footprints", required=True)
    parser.add_argument("--directory", help="the batch's output folder (default: a scratch folder)")
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=400)
    parser.add_argument("--out", default="block.png")
    parser.add_argument("--blend", help="also save the scene as this .blend")
    args = parser.parse_args(argv)

    sys.path.insert(0, str(REPO))
    import bpy

    import aim2pc_addon

    bpy.ops.wm.read_factory_settings(use_empty=True)
    aim2pc_addon.register()
    try:
        scene = bpy.context.scene
        started = time.monotonic()
        directory = args.directory or tempfile.mkdtemp(prefix="aim2pc_block_")
        result = bpy.ops.aim2pc.import_block(image=str(Path(args.image).resolve()),
                                             footprints=str(Path(args.footprints).resolve()),
                                             directory=str(Path(directory).resolve()), points=args.points)
        print(f"imported in {time.monotonic() - started:.1f} s ({sorted(result)}): {aim2pc_addon.jobs.status.text}")
        print(f"scene georeference: SRID {scene.get('SRID')}, crs x {scene.get('crs x')}, crs y {scene.get('crs y')}")
        collection = next(c for c in scene.collection.children if c.name.startswith("Block"))
        plane = next(o for o in collection.objects if o.name.endswith("orthophoto"))

        add_sky_and_sun(scene)

        size = max(plane.dimensions.x, plane.dimensions.y)
        centre = plane.matrix_world @ plane.data.vertices[0].co
        target = (centre.x + plane.dimensions.x / 2, centre.y - plane.dimensions.y / 2, 2.0)
        view = bpy.data.objects.new("AIM2PC bench camera", bpy.data.cameras.new("AIM2PC bench camera"))
        view.data.lens = 35.0
        view.data.clip_end = 20.0 * size
        look_at(view, target, azimuth_deg=25.0, elevation_deg=40.0, distance=1.05 * size)
        scene.collection.objects.link(view)
        scene.camera = view
        scene.render.resolution_x, scene.render.resolution_y = args.width, args.height
        render_cycles(scene, args.samples, args.out)
        if args.blend:
            bpy.ops.wm.save_as_mainfile(filepath=str(Path(args.blend).resolve()))
    finally:
        aim2pc_addon.unregister()
    return 0


if __name__ == "__main__":
    sys.exit(main())
