"""The roof surface of the built solids against the nDSM, on the real sets (``../shared/realworld``), per rule.

    nice -n 10 python -m bench.results.real_surface [--sets ../shared/realworld/ign_bresse ...] [--json OUT.json]

Each set's buildings are built by the real ``batch`` (in this process, one worker, ``--mesh``), once per rule:

- ``default``: nothing given;
- ``true heights``: each building's eave and top from its ``buildings.json`` (``eave_height_proxy_m``,
  ``roof_height_p95_m``) given as its footprint's ``height`` and ``roof:height`` attributes, the image's roof;
- ``ndsm``, ``dsm+dtm``, ``lidar``, ``lidar 3/m2``, ``lidar 1/m2``: the set's surface models (the LAZ
  thinned at random to 3 and 1 points per m², seed 0, by ``bench.results.real_heights``); the model's roof
  shapes the solid where it holds data in ``engine.heights.surface.MIN_ROOF_COVERAGE`` of the footprint's cells
  (the record's ``roof_source``; each model's coverage is printed);
- ``..., image roof`` / ``..., surface roof``: the same model with its roof forced off (the image's roof on the
  model's eave and top, as before the model's roof shaped the solid) or forced on whatever its coverage: what
  ``MIN_ROOF_COVERAGE`` was chosen from.

Per building: the nDSM's cells inside the footprint (its part inside the image) against the solid's roof over
each cell centre (the highest roof triangle there; a cell the simplified outline leaves out is not counted, the
share counted printed); the surface RMSE is over all the cells of every building with truth, the top RMSE of the
records' ``top_height`` against ``roof_height_p95_m``. The nDSM is the truth's own LiDAR (each cell its highest
point), so a surface model's figures are consistency checks; the image's roof, the default's and the true
heights' are the real test of the roof's shape.
"""
from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from bench.results.real_heights import SETS, THIN_DENSITY, laz_of, real_sets, thinned_laz

THINNER_DENSITY = 1.0  # points per square metre: below the issue's, to see where the model's roof stops paying
FORCED = {"ndsm": ("image",), "lidar": ("image",), "lidar 3/m2": ("image", "surface"),
          "lidar 1/m2": ("image", "surface")}  # each rule's runs with its roof forced (module docstring)


def surface_flags(folder: Path, scratch: Path) -> dict:
    """Rule name -> batch's flags for the set's surface models."""
    laz = laz_of(folder)
    thinned = {}
    for density in (THIN_DENSITY, THINNER_DENSITY):
        thinned[density] = scratch / f"{folder.name}_{density:g}.laz"
        if not thinned[density].exists():
            thinned_laz(laz, thinned[density], density)
    return {"ndsm": ["--ndsm", str(folder / "ndsm_0.5m.tif")],
            "dsm+dtm": ["--dsm", str(folder / "dsm_0.5m.tif"), "--dtm", str(folder / "dtm_0.5m.tif")],
            "lidar": ["--lidar", str(laz)], f"lidar {THIN_DENSITY:g}/m2": ["--lidar", str(thinned[THIN_DENSITY])],
            f"lidar {THINNER_DENSITY:g}/m2": ["--lidar", str(thinned[THINNER_DENSITY])]}


def roof_coverages(folder: Path, flags: list, photo, polygons: dict) -> list:
    """The share of each footprint's cells the model of ``flags`` holds data in (SurfaceModel.roof_raster's)."""
    from engine.geo.footprints import rasterise
    from engine.heights.surface import open_surface_model

    files = {flag.lstrip("-"): value for flag, value in zip(flags[::2], flags[1::2])}
    model = open_surface_model(files, photo.crs, photo.bounds)
    found = []
    for polygon in polygons.values():
        mask = rasterise(polygon, photo.to_pixels, (0, 0), photo.rgb.shape[:2])
        found.append(model.roof_raster(polygon, photo, (0, 0, mask.shape[1], mask.shape[0]), mask, 100.0)[1])
    model.close()
    return found


def true_footprints(folder: Path, truth: dict, out: Path) -> Path:
    """The set's footprints with each building's true top and eave as its ``height`` and ``roof:height``."""
    document = json.loads((folder / "footprints.geojson").read_text())
    for feature in document["features"]:
        known = truth.get(feature["properties"].get("name"))
        if known is not None and known.get("height_valid"):
            feature["properties"]["height"] = known["roof_height_p95_m"]
            feature["properties"]["roof:height"] = known["roof_height_p95_m"] - known["eave_height_proxy_m"]
    out.write_text(json.dumps(document))
    return out


def run_batch(folder: Path, footprints: Path, out: Path, flags: list, min_roof_coverage: float | None = None) -> dict:
    """The real batch (engine.cli, one worker, in this process) on the set; its manifest. ``min_roof_coverage``
    in place of engine.heights.surface.MIN_ROOF_COVERAGE for this run (None: the engine's)."""
    from engine.cli import main
    from engine.heights import surface

    chosen = surface.MIN_ROOF_COVERAGE
    if min_roof_coverage is not None:
        surface.MIN_ROOF_COVERAGE = min_roof_coverage
    try:
        status = main(["batch", "--image", str(folder / "image.tif"), "--footprints", str(footprints), "--out",
                       str(out), "--id-field", "name", "--mesh", "--quiet", "--workers", "1", *flags])
    finally:
        surface.MIN_ROOF_COVERAGE = chosen
    if status != 0:
        raise SystemExit(f"batch failed on {folder} with {flags}")
    return json.loads((out / "manifest.json").read_text())


def ndsm_cells(folder: Path, polygon) -> tuple:
    """(cell centres in the CRS, nDSM heights) of the set's nDSM inside ``polygon``."""
    import rasterio
    import shapely

    with rasterio.open(folder / "ndsm_0.5m.tif") as dataset:
        values = dataset.read(1, masked=True).astype(np.float64).filled(np.nan)
        a, b, c, d, e, f = tuple(dataset.transform)[:6]
    rows, cols = np.mgrid[0:values.shape[0], 0:values.shape[1]]
    x, y = a * (cols + 0.5) + b * (rows + 0.5) + c, d * (cols + 0.5) + e * (rows + 0.5) + f
    inside = shapely.contains_xy(polygon, x, y) & np.isfinite(values)
    return np.column_stack([x[inside], y[inside]]), values[inside]


def measure(folder: Path, manifest: dict, out: Path, truth: dict, polygons: dict) -> list[dict]:
    """Per building with truth: its record's top, its roof's cells' errors against the nDSM, its roof_source."""
    from engine.lod2.solid import load_solid

    origin = np.asarray(manifest["origin"], dtype=np.float64)
    found = []
    for entry in manifest["buildings"]:
        known = truth.get(entry["id"])
        if not known or not known.get("height_valid") or entry["status"] != "done":
            continue
        xy, ndsm = ndsm_cells(folder, polygons[entry["id"]])
        roof = load_solid(out / "buildings" / f"{entry['id']}.solid.npz").roof_heights_at(xy - origin)
        counted = np.isfinite(roof)
        found.append({"id": entry["id"], "top": entry["top_height"], "true_top": known["roof_height_p95_m"],
                      "errors": (roof[counted] - ndsm[counted]).tolist(), "counted": float(counted.mean()),
                      "roof_source": entry.get("roof_source"), "height_source": entry["height_source"]})
    return found


def rmse(values) -> float:
    values = np.asarray(list(values), dtype=np.float64)
    return math.sqrt(float(np.mean(values ** 2))) if values.size else float("nan")


def main(argv=None) -> int:
    from shapely.geometry import box

    from engine.geo.footprints import clean_polygon, read_footprints
    from engine.geo.orthophoto import read_orthophoto

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=list(SETS))
    parser.add_argument("--json", help="write the per-rule figures here")
    args = parser.parse_args(argv)
    folders = real_sets(args.sets)
    per_rule, coverages = {}, {}
    with tempfile.TemporaryDirectory() as scratch:
        scratch = Path(scratch)
        for folder in folders:
            photo = read_orthophoto(folder / "image.tif")
            truth = {b["name"]: b for b in json.loads((folder / "buildings.json").read_text())["buildings"]}
            polygons = {f.id: clean_polygon(f.geometry)[0].intersection(box(*photo.bounds))
                        for f in read_footprints(folder / "footprints.geojson", photo.crs, "name")}
            runs = {"default": (folder / "footprints.geojson", [], None),
                    "true heights": (true_footprints(folder, truth, scratch / f"{folder.name}_true.geojson"), [],
                                     None)}
            for rule, flags in surface_flags(folder, scratch).items():
                runs[rule] = (folder / "footprints.geojson", flags, None)
                for forced in FORCED.get(rule, ()):
                    runs[f"{rule}, {forced} roof"] = (folder / "footprints.geojson", flags,
                                                      1.01 if forced == "image" else 0.0)
                coverages.setdefault(rule, []).extend(roof_coverages(folder, flags, photo, polygons))
            for rule, (footprints, flags, coverage) in runs.items():
                out = scratch / f"{folder.name}_{len(per_rule.get(rule, []))}_{abs(hash(rule))}"
                manifest = run_batch(folder, footprints, out, flags, coverage)
                per_rule.setdefault(rule, []).extend(
                    {"set": folder.name, **row} for row in measure(folder, manifest, out, truth, polygons))
    print("| rule | buildings (roof from the model) | top RMSE m | roof surface RMSE m | cells counted |")
    print("| --- | --- | --- | --- | --- |")
    summary = {}
    for rule, rows in per_rule.items():
        summary[rule] = {"buildings": len(rows), "surface_roofs": sum(row["roof_source"] == "surface" for row in rows),
                         "top_rmse": rmse(row["top"] - row["true_top"] for row in rows),
                         "surface_rmse": rmse(error for row in rows for error in row["errors"]),
                         "counted": float(np.mean([row["counted"] for row in rows]))}
        item = summary[rule]
        print(f"| {rule} | {item['buildings']} ({item['surface_roofs']}) | {item['top_rmse']:.2f} | "
              f"{item['surface_rmse']:.2f} | {item['counted']:.0%} |")
    print("\nper building, roof surface RMSE m (roof source):")
    for rule, rows in per_rule.items():
        print(f"  {rule}: " + ", ".join(f"{row['set'][4:]}/{row['id']} {rmse(row['errors']):.2f}"
                                        f" ({row['roof_source']})" for row in rows))
    print("\nthe models' coverage of the footprints' cells (min / median / max), against MIN_ROOF_COVERAGE:")
    for rule, found in coverages.items():
        print(f"  {rule}: {min(found):.2f} / {float(np.median(found)):.2f} / {max(found):.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"summary": summary, "buildings": per_rule, "coverage": coverages},
                                              indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
