"""Does the generator's Blender path agree with the engine's? On RoofGraphDataset meshes (run with the bpy module):

- the mask rendered as a pass of the mesh alone (aim2pc_addon.datagen.render.render_mask, over the image's
  own crop) against the mask prepare draws from the roof label (engine.core.masks.polygon_mask): IoU;
- points sampled in Blender (aim2pc_addon.datagen.sampling, Geometry Nodes) against points sampled by the
  engine (engine.data.prepare.sample_mesh) from the same OBJ: Chamfer distance in the engine sample's normalised
  frame, beside a second independent engine sample (the two-sample ceiling of CONVENTIONS.md).

    python -m bench.results.datagen_agreement [--source ../shared/datasets/RoofGraphDataset] [--buildings 40] [--points 10000]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--source", default=str(REPO.parent / "shared" / "datasets" / "RoofGraphDataset"))
    parser.add_argument("--buildings", type=int, default=40, help="evenly spaced over the sorted names")
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--out", help="write per-building figures as JSON here")
    args = parser.parse_args()

    import bpy
    import cv2
    import trimesh

    from aim2pc_addon.datagen import dataset
    from aim2pc_addon.datagen import render, sampling, scene
    from engine.core.imaging import read_image
    from engine.core.masks import polygon_mask
    from engine.training.metrics import cloud_metrics
    from engine.data.prepare import find_buildings, read_label, sample_mesh, seed_of
    from engine.roof.prior import normalise

    source = Path(args.source)
    if not (source / "res_obj").is_dir():
        print(f"no RoofGraphDataset at {source}: nothing to check", file=sys.stderr)
        return 0
    names = find_buildings(source)
    names = [names[i] for i in np.linspace(0, len(names) - 1, min(args.buildings, len(names))).astype(int)]
    rows = []
    with tempfile.TemporaryDirectory() as work:
        for name in names:
            bpy.ops.wm.read_factory_settings(use_empty=True)
            image = read_image(source / "dt_roof_image" / f"{name}.jpg")
            height, width = image.shape[:2]
            label = polygon_mask(*read_label(source / "dt_roof_label" / f"{name}.verts",
                                             source / "dt_roof_label" / f"{name}.faces"), (height, width))
            mesh = trimesh.load(str(source / "res_obj" / f"{name}.obj"), process=False, force="mesh")
            obj_vertices = np.asarray(mesh.vertices)
            # OBJ (X, Y, Z), Y up, over pixel (X, -Z): one metre per source pixel, building frame (X, Z, Y).
            world = np.column_stack([obj_vertices[:, 0], obj_vertices[:, 2], obj_vertices[:, 1]])
            building = scene.mesh_object(name, world, np.asarray(mesh.faces), bpy.context.scene.collection)
            frame = dataset.Frame.from_crop(left=0.0, top=0.0, width=width, height=height, gsd=1.0)
            mask_path = os.path.join(work, f"{name}.png")
            render.render_mask(bpy.context.scene, building, frame, mask_path)
            rendered = cv2.imread(mask_path, cv2.IMREAD_GRAYSCALE) > 127
            iou = float((rendered & label).sum() / max((rendered | label).sum(), 1))

            blender = sampling.sample_surface(building, args.points, seed_of(name) + 1)
            engine_a = sample_mesh(source / "res_obj" / f"{name}.obj", args.points, seed_of(name))
            engine_b = sample_mesh(source / "res_obj" / f"{name}.obj", args.points, seed_of(name) + 7)
            centroid, radius, truth = normalise(engine_a)
            cd_blender = cloud_metrics((blender - centroid) / radius, truth)["cd"]
            cd_engine = cloud_metrics((engine_b - centroid) / radius, truth)["cd"]
            rows.append({"name": name, "width": width, "height": height, "mask_iou": iou,
                         "cd_blender_engine": cd_blender, "cd_engine_engine": cd_engine})
            print(f"{name}: {width}x{height} mask IoU {iou:.4f}, CD x1e-3 Blender-engine {cd_blender * 1e3:.3f}, "
                  f"engine-engine {cd_engine * 1e3:.3f}", flush=True)
    ious = np.array([r["mask_iou"] for r in rows])
    cd_b = np.array([r["cd_blender_engine"] for r in rows]) * 1e3
    cd_e = np.array([r["cd_engine_engine"] for r in rows]) * 1e3
    print(f"\n{len(rows)} RoofGraphDataset buildings, {args.points} points:")
    print(f"  rendered mask vs label mask: mean IoU {ious.mean():.4f} (min {ious.min():.4f}, "
          f"p5 {np.percentile(ious, 5):.4f}, median {np.median(ious):.4f})")
    print(f"  CD x 10^-3, Blender vs engine sample: mean {cd_b.mean():.3f} (median {np.median(cd_b):.3f})")
    print(f"  CD x 10^-3, engine vs engine sample (two-sample ceiling): mean {cd_e.mean():.3f} "
          f"(median {np.median(cd_e):.3f})")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
