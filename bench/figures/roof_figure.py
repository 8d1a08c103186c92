"""Figure: validation buildings whose roofs the hip rule gets wrong, as photo | truth | hip prior | default.

    python -m bench.figures.roof_figure --data data/roofgraph --metrics metrics_label.json --out docs/roofs.png

The buildings are the four validation buildings (of those scored in
``--metrics``, an ``engine evaluate`` report with label masks) where the true
roof field beats the hip rule by the most in F-Score@0.001: the gable and
mixed roofs. Each cloud (the ground truth's 10,000 points, the hip-roof prior
of the label mask, the default model's reconstruction) is built with the
add-on's scene builder and rendered with Cycles on the CPU from one oblique
view per building.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def clouds_of(item, pipeline, points: int):
    from engine.core.camera import Letterbox
    from engine.roof.prior import PRIOR_SEED, extrusion_in_source

    box = Letterbox(width=int(item["letterbox"][0]), height=int(item["letterbox"][1]))
    mask = item["mask"].astype(bool)
    output = pipeline([item["image"]], [mask], letterboxes=[box], points=points)
    truth = item["points"].astype(np.float64) * float(item["radius"]) + item["centroid"]
    return box, {"truth": truth, "hip prior": extrusion_in_source(mask, box, points, "hip", PRIOR_SEED),
                 "default": output.building_points(0)}


def render(scene_module, bpy, cloud, image_path, size, out):
    from bench.figures.render_scene import look_at

    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    result = SimpleNamespace(points=cloud, centroid=cloud.mean(0), radius=1.0, camera=np.zeros(3),
                             image_size=size, units_per_pixel=1.0, mask=None, settings={})
    objects = scene_module.build(scene, result, image_path, set_scene_camera=False)
    world = bpy.data.worlds.new("sky")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.55, 0.62, 0.75, 1.0)
    scene.world = world
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 3.0
    sun.rotation_euler = (math.radians(40.0), 0.0, math.radians(30.0))
    scene.collection.objects.link(sun)
    extent = max(size)
    view = bpy.data.objects.new("view", bpy.data.cameras.new("view"))
    view.data.lens = 40.0
    view.data.clip_end = 100.0 * extent
    target = (float(cloud[:, 0].mean()), float(cloud[:, 1].mean()), 40.0)
    look_at(view, target, azimuth_deg=30.0, elevation_deg=35.0, distance=1.5 * extent)
    scene.collection.objects.link(view)
    scene.camera = view
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 16
    scene.render.resolution_x = scene.render.resolution_y = 240
    scene.render.image_settings.file_format = "PNG"
    scene.render.filepath = str(out)
    scene.view_settings.view_transform = "Standard"
    bpy.ops.render.render(write_still=True)
    del objects


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True)
    parser.add_argument("--metrics", required=True, help="an engine evaluate report with label masks")
    parser.add_argument("--count", type=int, default=4)
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--out", default="docs/roofs.png")
    args = parser.parse_args(argv)

    import bpy
    import cv2

    import aim2pc_addon.reconstruct.scene as scene_module
    from engine.data.dataset import PreparedDataset
    from engine.pipeline import ReconstructionPipeline

    report = json.loads(Path(args.metrics).read_text())
    rows = sorted(report["per_building"], key=lambda r: r["hip"]["f_0.001"] - r["oracle_field"]["f_0.001"])
    names = [row["name"] for row in rows[:args.count]]
    data = PreparedDataset(args.data, split="val")
    index = {name: i for i, name in enumerate(data.names)}
    pipeline = ReconstructionPipeline.from_checkpoints()
    scratch = Path(tempfile.mkdtemp(prefix="aim2pc_figure_"))
    tiles = []
    for name in names:
        item = data[index[name]]
        box, clouds = clouds_of(item, pipeline, args.points)
        photo = scratch / f"{name}.png"
        source = REPO.parent / "shared" / "datasets" / "RoofGraphDataset" / "dt_roof_image" / f"{name}.jpg"
        cv2.imwrite(str(photo), cv2.imread(str(source)))
        row = [cv2.resize(item["image"][..., ::-1], (240, 240), interpolation=cv2.INTER_AREA)]
        for label, cloud in clouds.items():
            out = scratch / f"{name}_{label.replace(' ', '_')}.png"
            render(scene_module, bpy, cloud, str(photo), (box.width, box.height), out)
            tile = cv2.imread(str(out))
            cv2.putText(tile, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
            row.append(tile)
        tiles.append(np.concatenate(row, axis=1))
        print(f"{name}: rendered")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(Path(args.out)), np.concatenate(tiles, axis=0))
    print(f"wrote {args.out} ({', '.join(names)})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
