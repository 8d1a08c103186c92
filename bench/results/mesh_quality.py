"""How good the LoD2 solids are: closedness, size, planarity, accuracy against the ground truth, speed.

    nice -n 19 python -m bench.results.mesh_quality --data data/roofgraph --limit 40

For each validation building of a prepared dataset: reconstruct the cloud
with the models (default: the bundled ones; 10,000 points, seed 0, as
``evaluate`` does), build the solid as ``reconstruct`` does, from the roof
network's height field and the building's roof label mask at source
resolution (from the RoofGraphDataset beside it), and
print: the watertight share, triangles and planar faces per building (median,
90th percentile), the largest distance of a roof face's vertex from its plane
(source pixels; the dataset's roofs rise 70), Chamfer distance and F-scores of
10,000 points sampled from the solid against the ground truth beside the
cloud's own and those of a points-to-volume mesh (an occupancy grid of the
cloud, marching cubes; what the add-on's volume option does) and of the solid
built without steps (one height per vertex), and the time to build each.
``--out`` also writes the per-building figures as JSON. Needs scikit-image
(``pip install -r bench/requirements.txt``).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
ROOFGRAPH = REPO.parent / "shared" / "datasets" / "RoofGraphDataset"
VOXELS = 120  # grid cells along the cloud's longest side, as the add-on's volume mesher uses


def label_mask(source: Path, name: str, width: int, height: int) -> np.ndarray:
    from engine.core.masks import polygon_mask
    from engine.data.prepare import read_label

    vertices, faces = read_label(source / "dt_roof_label" / f"{name}.verts", source / "dt_roof_label" / f"{name}.faces")
    return polygon_mask(vertices, faces, (height, width))


def prepared_buildings(root: Path, split: str, limit: int):
    """The npz arrays (plus name) of a prepared dataset's split, read directly (any layout version)."""
    index = json.loads((root / "index.json").read_text())
    names = [entry["name"] for entry in index["buildings"] if entry.get("split") == split][:limit]
    for name in names:
        with np.load(root / "buildings" / f"{name}.npz") as arrays:
            yield {"name": name, **{key: arrays[key] for key in arrays.files}}


def volume_mesh(points: np.ndarray, voxels: int = VOXELS):
    """Points -> occupancy grid (each point fills a ball of about 2.5 cells) -> marching cubes."""
    import trimesh
    from scipy import ndimage
    from skimage.measure import marching_cubes

    low = points.min(axis=0)
    size = float(np.ptp(points, axis=0).max()) / voxels
    cells = np.floor((points - low) / size).astype(int) + 4
    grid = np.zeros(cells.max(axis=0) + 5, dtype=np.float32)
    np.add.at(grid, tuple(cells.T), 1.0)
    radius = 2.5
    ball = np.linalg.norm(np.mgrid[-3:4, -3:4, -3:4], axis=0) <= radius
    occupied = ndimage.binary_dilation(grid > 0, ball)
    smooth = ndimage.gaussian_filter(occupied.astype(np.float32), 1.0)
    vertices, faces, _, _ = marching_cubes(smooth, 0.5)
    return trimesh.Trimesh((vertices - 4) * size + low, faces, process=False)


def sample(mesh, count: int, seed: int = 0) -> np.ndarray:
    import trimesh

    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(points, dtype=np.float64)


def quantiles(values) -> str:
    values = np.asarray(values, dtype=np.float64)
    return f"median {np.median(values):.4g}, p90 {np.percentile(values, 90):.4g}, max {values.max():.4g}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(REPO / "data" / "roofgraph"), help="a prepared dataset")
    parser.add_argument("--source", default=str(ROOFGRAPH), help="the RoofGraphDataset (for the label masks)")
    parser.add_argument("--checkpoint", help="default: the bundled model")
    parser.add_argument("--roof-checkpoint", help="the roof network (default: the bundled one)")
    parser.add_argument("--split", default="val", choices=["train", "val"])
    parser.add_argument("--limit", type=int, default=40)
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", help="per-building figures as JSON")
    args = parser.parse_args(argv)

    import torch

    from engine.core.camera import Letterbox
    from engine.core.imaging import unletterbox
    from engine.lod2.solid import build_solid, solid_problem
    from engine.pipeline import ReconstructionPipeline
    from engine.training.metrics import cloud_metrics, mean_metrics

    torch.set_num_threads(1)
    pipeline = ReconstructionPipeline.from_checkpoints(args.checkpoint, args.roof_checkpoint)
    rows = []
    buildings = list(prepared_buildings(Path(args.data), args.split, args.limit))
    for index, item in enumerate(buildings):
        name = str(item["name"])
        box = Letterbox(width=int(item["letterbox"][0]), height=int(item["letterbox"][1]))
        output = pipeline([item["image"]], [item["mask"].astype(bool)], letterboxes=[box], points=args.points,
                          seed=args.seed)
        building = output.building_points(0)
        mask = label_mask(Path(args.source), name, box.width, box.height)
        # What reconstruct hands the mesher: the roof network's field at source resolution.
        roof_heights = output.roof_heights(0, mask)
        truth = item["points"].astype(np.float64)

        def scored(points):
            return cloud_metrics((points - item["centroid"]) / float(item["radius"]), truth)

        started = time.perf_counter()
        solid = build_solid(mask, 1.0, roof_heights=roof_heights)
        solid_seconds = time.perf_counter() - started
        started = time.perf_counter()
        volume = volume_mesh(building)
        volume_seconds = time.perf_counter() - started
        row = {"name": name, "watertight": solid_problem(solid) is None, "fallback": solid.flat_fallback,
               "triangles": len(solid.faces), "surfaces": len(solid.surfaces), "planes": len(solid.planes),
               "plane_distance": solid.roof_plane_distance(), "seconds": solid_seconds,
               "volume_seconds": volume_seconds, "volume_triangles": len(volume.faces),
               "volume_watertight": bool(volume.is_watertight),
               "mesh": scored(sample(solid.to_trimesh(), args.points, args.seed)), "cloud": scored(building),
               "volume": scored(sample(volume, args.points, args.seed)), "warnings": solid.warnings}
        continuous = build_solid(mask, 1.0, roof_heights=roof_heights, roof_steps=False)
        row.update(continuous_mesh=scored(sample(continuous.to_trimesh(), args.points, args.seed)),
                   continuous_triangles=len(continuous.faces),
                   continuous_plane_distance=continuous.roof_plane_distance())
        if "roof_height" in item:  # layout 2: the true roof heights, what a perfect roof network would give
            true_heights = np.where(mask, unletterbox(item["roof_height"], box), 0.0)
            from_truth = build_solid(mask, 1.0, roof_heights=true_heights)
            row.update(truth_mesh=scored(sample(from_truth.to_trimesh(), args.points, args.seed)),
                       truth_watertight=solid_problem(from_truth) is None, truth_triangles=len(from_truth.faces),
                       truth_plane_distance=from_truth.roof_plane_distance())
        rows.append(row)
        print(f"{index + 1}/{len(buildings)} {name}: {row['triangles']} triangles, {row['planes']} planes, "
              f"CD mesh {row['mesh']['cd'] * 1e3:.3f} cloud {row['cloud']['cd'] * 1e3:.3f} "
              f"volume {row['volume']['cd'] * 1e3:.3f} e-3, {solid_seconds:.2f} s", flush=True)

    count = len(rows)
    print(f"\n{count} {args.split} buildings, {args.points} points, seed {args.seed}, "
          f"model {args.checkpoint or 'bundled default'}")
    print(f"watertight: {sum(r['watertight'] for r in rows)}/{count}; flat-roof fallbacks: "
          f"{sum(r['fallback'] for r in rows)}; volume meshes watertight: {sum(r['volume_watertight'] for r in rows)}")
    print(f"triangles per building: {quantiles([r['triangles'] for r in rows])}")
    print(f"planar faces per building: {quantiles([r['surfaces'] for r in rows])}; "
          f"roof planes: {quantiles([r['planes'] for r in rows])}")
    print(f"largest roof-vertex distance from its plane (source px): {quantiles([r['plane_distance'] for r in rows])}")
    print("| | CD x 10^-3 | F-Score@0.001 | F-Score@0.02 |\n| --- | --- | --- | --- |")
    truth = [r for r in rows if "truth_mesh" in r]
    for key, label in (("mesh", "LoD2 solid of the roof network's field (10,000 samples)"), ("cloud", "the cloud itself"),
                       ("continuous_mesh", "the same, one height per vertex (no steps)"),
                       ("volume", "volume mesh of the cloud (10,000 samples)"),
                       ("truth_mesh", "LoD2 solid of the true roof heights (10,000 samples)")):
        if not all(key in r for r in rows):
            continue
        mean = mean_metrics([r[key] for r in rows])
        print(f"| {label} | {mean['cd'] * 1e3:.3f} | {mean['f_0.001']:.3f} | {mean['f_0.02']:.3f} |")
    print(f"without steps: triangles {quantiles([r['continuous_triangles'] for r in rows])}, roof-vertex distance "
          f"{quantiles([r['continuous_plane_distance'] for r in rows])}")
    if truth:
        print(f"solids of the true roof heights: watertight {sum(r['truth_watertight'] for r in truth)}/{len(truth)}, "
              f"triangles {quantiles([r['truth_triangles'] for r in truth])}, roof-vertex distance "
              f"{quantiles([r['truth_plane_distance'] for r in truth])}")
    print(f"time per building: solid {quantiles([r['seconds'] for r in rows])} s; "
          f"volume mesh {quantiles([r['volume_seconds'] for r in rows])} s")
    if args.out:
        from engine.core.files import atomic_path

        with atomic_path(args.out) as temporary:
            temporary.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
