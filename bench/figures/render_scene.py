"""Render what the Blender add-on builds, headless with Cycles on the CPU, to a PNG (a JPEG for .jpg).

    python -m bench.figures.render_scene --image house.jpg --mask house_mask.png --out docs/scene.png
    python -m bench.figures.render_scene --image ../shared/realworld/ign_bresse/image.tif \
        --footprints ../shared/realworld/ign_bresse/footprints.geojson --id-field name \
        --sun-azimuth 124 --sun-elevation 48 --width 800 --height 500 --out docs/block_bresse.jpg

It registers the add-on from this repository with the bpy module in an empty scene and runs Reconstruct
exactly as the panel does (synchronously: there is no event loop), or, given ``--footprints``, Import City
Block as LoD2 solids on the orthophoto. The add-on lights the empty scene itself: one sun, the photo's where
``--sun-azimuth`` and ``--sun-elevation`` give it (or the engine solved it), a sky without a sun disc, the
Standard view transform. A viewing camera of its own looks at the result obliquely and Cycles renders. ``--view
fitted`` renders through Reconstruct's fitted camera instead (a top view that should show the cloud exactly
on its building). ``--roofgraph NAME`` takes the image and its roof-label mask from
../shared/datasets/RoofGraphDataset.
"""
from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
ROOFGRAPH = REPO.parent / "shared" / "datasets" / "RoofGraphDataset"


def roofgraph_inputs(name: str, folder: Path) -> tuple[str, str]:
    """The dataset's image and a footprint mask drawn from its roof label (written to ``folder``)."""
    import cv2

    from engine.core.masks import polygon_mask
    from engine.data.prepare import read_label

    image = ROOFGRAPH / "dt_roof_image" / f"{name}.jpg"
    vertices, faces = read_label(ROOFGRAPH / "dt_roof_label" / f"{name}.verts",
                                 ROOFGRAPH / "dt_roof_label" / f"{name}.faces")
    shape = cv2.imread(str(image)).shape[:2]
    mask_path = folder / f"{name}_mask.png"
    cv2.imwrite(str(mask_path), polygon_mask(vertices, faces, shape).astype("uint8") * 255)
    return str(image), str(mask_path)


def prior_result(image: str, mask: str, points: int, gsd: float | None):
    """A Reconstruction-shaped result from the hip-roof prior alone (engine.roof.prior), no network."""
    from types import SimpleNamespace

    from engine.core.imaging import read_image
    from engine.core.masks import read_mask
    from engine.roof.prior import BuildingPrior

    rgb = read_image(image)
    building_mask = read_mask(mask, rgb.shape[:2])
    prior = BuildingPrior.from_source_mask(building_mask, count=points)
    units = 1.0 if gsd is None else gsd
    return SimpleNamespace(points=prior.points * units, centroid=prior.centroid * units,
                           radius=prior.radius * units, camera=prior.camera,
                           image_size=(rgb.shape[1], rgb.shape[0]), units_per_pixel=units,
                           mask=building_mask, settings={"source": "hip-roof prior"})


@contextmanager
def registered_addon():
    """The add-on from this repository, registered in an empty scene (as a fresh ``blender --background``);
    unregistered on the way out."""
    import bpy

    import aim2pc_addon

    bpy.ops.wm.read_factory_settings(use_empty=True)
    aim2pc_addon.register()
    try:
        yield aim2pc_addon
    finally:
        aim2pc_addon.unregister()


def look_at(camera, target, azimuth_deg: float, elevation_deg: float, distance: float) -> None:
    from mathutils import Vector

    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    offset = Vector((math.cos(el) * math.sin(az), -math.cos(el) * math.cos(az), math.sin(el))) * distance
    camera.location = Vector(target) + offset
    camera.rotation_euler = (-offset).to_track_quat("-Z", "Y").to_euler()


def add_bench_camera(scene, target, lens: float, clip_end: float, azimuth_deg: float, elevation_deg: float,
                     distance: float, resolution: tuple[int, int]) -> None:
    """A camera looking at ``target`` from the given direction and distance, made the scene's camera."""
    import bpy

    view = bpy.data.objects.new("AIM2PC bench camera", bpy.data.cameras.new("AIM2PC bench camera"))
    view.data.lens = lens
    view.data.clip_end = clip_end
    look_at(view, target, azimuth_deg=azimuth_deg, elevation_deg=elevation_deg, distance=distance)
    scene.collection.objects.link(view)
    scene.camera = view
    scene.render.resolution_x, scene.render.resolution_y = resolution


def render_cycles(scene, samples: int, out, blend=None) -> None:
    """Render the scene's camera with Cycles on the CPU (denoised) to a PNG (a JPEG for .jpg); given ``blend``, then save the
    scene as that .blend."""
    import bpy

    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_denoising = True
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "JPEG" if Path(out).suffix.lower() in (".jpg", ".jpeg") else "PNG"
    scene.render.filepath = str(Path(out).resolve())
    started = time.monotonic()
    bpy.ops.render.render(write_still=True)
    print(f"rendered {scene.render.filepath} in {time.monotonic() - started:.1f} s")
    if blend:
        Path(blend).parent.mkdir(parents=True, exist_ok=True)
        bpy.ops.wm.save_as_mainfile(filepath=str(Path(blend).resolve()))


def add_render_arguments(parser: argparse.ArgumentParser, width: int, height: int, out: str) -> None:
    """The options of render_cycles and the picture: --samples, --width, --height, --out, --blend."""
    parser.add_argument("--samples", type=int, default=16)
    parser.add_argument("--width", type=int, default=width)
    parser.add_argument("--height", type=int, default=height)
    parser.add_argument("--out", default=out)
    parser.add_argument("--blend", help="also save the scene as this .blend")


def render_block(args) -> None:
    """Import City Block of ``args.image`` and ``args.footprints`` (LoD2 solids) and render it obliquely."""
    import bpy

    with registered_addon() as aim2pc_addon:
        scene = bpy.context.scene
        started = time.monotonic()
        directory = args.directory or tempfile.mkdtemp(prefix="aim2pc_block_")
        sun = {"sun_elevation": args.sun_elevation or 0.0,
               "sun_azimuth": args.sun_azimuth if args.sun_azimuth is not None else -1.0}
        result = bpy.ops.aim2pc.import_block(image=str(Path(args.image).resolve()),
                                             footprints=str(Path(args.footprints).resolve()),
                                             directory=str(Path(directory).resolve()), points=args.points,
                                             id_field=args.id_field or "", **sun)
        print(f"imported in {time.monotonic() - started:.1f} s ({sorted(result)}): "
              f"{aim2pc_addon.common.jobs.status.text}")
        collection = next(c for c in scene.collection.children if c.name.startswith("Block"))
        plane = next(o for o in collection.objects if o.name.endswith("orthophoto"))
        lamps = [(o.name, o.get("aim2pc_sun"), o.get("aim2pc_sun_azimuth"), o.get("aim2pc_sun_elevation"))
                 for o in scene.objects if o.type == "LIGHT"]
        print(f"lights: {lamps}; view transform {scene.view_settings.view_transform}")
        size = max(plane.dimensions.x, plane.dimensions.y)
        corner = plane.matrix_world @ plane.data.vertices[0].co  # the orthophoto's top-left
        target = (corner.x + plane.dimensions.x / 2, corner.y - plane.dimensions.y / 2, 2.0)
        # From the south-south-east, steep and close enough that the orthophoto fills the frame (below the
        # horizon the sky is black).
        add_bench_camera(scene, target, lens=35.0, clip_end=20.0 * size, azimuth_deg=20.0, elevation_deg=58.0,
                         distance=1.0 * size, resolution=(args.width, args.height))
        render_cycles(scene, args.samples, args.out, args.blend)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--image")
    parser.add_argument("--mask")
    parser.add_argument("--footprints", help="a block: Import City Block of --image (an orthophoto) and these")
    parser.add_argument("--id-field", help="with --footprints: the footprint property naming each building")
    parser.add_argument("--directory", help="with --footprints: the batch's output folder (default: a scratch one)")
    parser.add_argument("--sun-azimuth", type=float, help="the photo's sun, degrees clockwise from north")
    parser.add_argument("--sun-elevation", type=float, help="the photo's sun, degrees above the horizon")
    parser.add_argument("--roofgraph", metavar="NAME", help="a RoofGraphDataset building instead of --image/--mask")
    parser.add_argument("--checkpoint", help="default: the bundled engine/models checkpoint")
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--steps", type=int, default=0, help="0: the model's default")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gsd", type=float, help="metres per pixel: build at true size")
    parser.add_argument("--mesh", action="store_true", help="also build the points-to-volume mesh")
    parser.add_argument("--prior", action="store_true",
                        help="build the engine's hip-roof prior of the mask instead of running the network "
                             "(to check the scene without a trained model; goes through scene.build directly)")
    parser.add_argument("--view", choices=("oblique", "fitted"), default="oblique")
    add_render_arguments(parser, width=320, height=240, out="scene.png")
    args = parser.parse_args(argv)
    if args.footprints:
        if not args.image:
            parser.error("--footprints needs --image, the orthophoto")
        render_block(args)
        return 0

    scratch = Path(tempfile.mkdtemp(prefix="aim2pc_render_"))
    if args.roofgraph:
        args.image, args.mask = roofgraph_inputs(args.roofgraph, scratch)
    if not args.image:
        parser.error("give --image and --mask, or --roofgraph NAME")

    import bpy

    with registered_addon() as aim2pc_addon:
        scene = bpy.context.scene
        settings = scene.aim2pc
        settings.image = str(Path(args.image).resolve())
        settings.mask = str(Path(args.mask).resolve()) if args.mask else ""
        settings.checkpoint = str(Path(args.checkpoint).resolve()) if args.checkpoint else ""
        settings.points, settings.steps, settings.seed = args.points, args.steps, args.seed
        settings.use_gsd = args.gsd is not None
        settings.gsd = args.gsd or 0.1
        settings.make_mesh = args.mesh
        settings.sun_elevation = args.sun_elevation or 0.0
        settings.sun_azimuth = args.sun_azimuth if args.sun_azimuth is not None else -1.0
        settings.setup_camera = True  # the figure looks through the fitted camera at the image's size
        started = time.monotonic()
        if args.prior:
            aim2pc_addon.reconstruct.scene.build(scene, prior_result(settings.image, settings.mask, args.points, args.gsd),
                                     settings.image, make_mesh=args.mesh, set_scene_camera=True)
        else:
            bpy.ops.aim2pc.reconstruct()
        print(f"reconstructed in {time.monotonic() - started:.1f} s: {aim2pc_addon.common.jobs.status.text}")

        collection = next(c for c in scene.collection.children if c.name.startswith(Path(args.image).stem))
        cloud = next(o for o in collection.objects if o.name.endswith(" cloud"))
        plane = next(o for o in collection.objects if o.name.endswith(" photo"))
        fitted = next(o for o in collection.objects if o.type == "CAMERA")
        if args.mesh:
            cloud.hide_render = True  # show the mesh on its own

        if args.view == "fitted":
            scene.camera = fitted
            aspect = scene.render.resolution_x / scene.render.resolution_y
            width = args.width
            scene.render.resolution_x, scene.render.resolution_y = width, max(1, round(width / aspect))
        else:
            width_units, height_units = plane.dimensions.x, plane.dimensions.y
            points = [cloud.matrix_world @ v.co for v in cloud.data.vertices]
            top = max(p.z for p in points)
            target = (sum(p.x for p in points) / len(points), sum(p.y for p in points) / len(points), top * 0.3)
            add_bench_camera(scene, target, lens=40.0, clip_end=100.0 * max(width_units, height_units),
                             azimuth_deg=30.0, elevation_deg=38.0, distance=1.7 * max(width_units, height_units, top),
                             resolution=(args.width, args.height))

        render_cycles(scene, args.samples, args.out, args.blend)
    return 0


if __name__ == "__main__":
    sys.exit(main())
