"""How well a block's LoD2 solids keep their footprints: each solid's ground area against its footprint's.

    python -m engine batch --image ORTHO.tif --footprints FOOTPRINTS --out DIR --mesh
    python -m bench.results.footprint_area --footprints FOOTPRINTS --out DIR [--id-field F]

For every building that ``batch --mesh`` finished, the area of its solid's
ground surface (the GLB's ``ground`` node, whatever the file's up axis) over
the area of its footprint polygon (as batch reads it: in the orthophoto's CRS,
repaired, the largest part of a multipolygon, holes cut out). Prints one
line per building and the median ratio; ``--json`` writes them too.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def ground_area(glb: Path) -> float:
    """The total area of a solid GLB's ground node (a plane, so any up axis gives the same)."""
    import trimesh

    scene = trimesh.load(glb, force="scene")
    return float(sum(mesh.area for name, mesh in scene.geometry.items() if name.startswith("ground")))


def area_ratios(out: Path, footprints: Path, id_field: str | None = None) -> list[dict]:
    from engine.geo.footprints import clean_polygon, read_footprints

    manifest = json.loads((out / "manifest.json").read_text())
    polygons = {footprint.id: clean_polygon(footprint.geometry)[0]
                for footprint in read_footprints(footprints, manifest["crs"], id_field)}
    rows = []
    for building in manifest["buildings"]:
        glb = out / "buildings" / f"{building['id']}.glb"
        if building["status"] != "done" or not glb.is_file():
            continue
        footprint = polygons[building["id"]].area
        solid = ground_area(glb)
        rows.append({"id": building["id"], "footprint_m2": footprint, "solid_m2": solid, "ratio": solid / footprint})
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="a batch --mesh output folder")
    parser.add_argument("--footprints", type=Path, required=True, help="the footprints that batch was given")
    parser.add_argument("--id-field", help="batch's --id-field, if it was given one")
    parser.add_argument("--json", type=Path, help="also write the per-building figures here")
    args = parser.parse_args(argv)
    rows = area_ratios(args.out, args.footprints, args.id_field)
    if not rows:
        raise SystemExit(f"no finished solids in {args.out} (run batch with --mesh)")
    for row in rows:
        print(f"{row['id']:>24}  footprint {row['footprint_m2']:9.2f} m2  solid {row['solid_m2']:9.2f} m2  "
              f"ratio {row['ratio']:.4f}")
    ratios = np.array([row["ratio"] for row in rows])
    print(f"{len(rows)} solids: median ratio {np.median(ratios):.4f} (min {ratios.min():.4f}, max {ratios.max():.4f}); "
          f"median |ratio - 1| {np.median(np.abs(ratios - 1)):.2%}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
