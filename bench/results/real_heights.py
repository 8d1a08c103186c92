"""Heights from a surface model against the LiDAR truth of the real sets (``../shared/realworld``).

    python -m bench.results.real_heights [--sets ../shared/realworld/ign_bresse ../shared/realworld/ign_montpellier]
        [--json OUT.json]

Per set and building (its ``buildings.json``: ``roof_height_p95_m`` the top, ``eave_height_proxy_m`` the eave,
``ground_elev_m`` the ground), per rule, the eave and top that ``batch`` would give it, without the networks
(the heights do not depend on them):

- ``default``: nothing given (the rule's default, 2 storeys and a 30 degree roof);
- ``ndsm``, ``dsm+dtm``, ``lidar``: the set's nDSM, its DSM with its DTM, its LAZ tile
  (``engine.heights.surface``, with the orthophoto, whose green pixels are not roof, as ``batch`` reads them),
  the rule falling to the default where the model does not cover a footprint;
- ``ndsm, heights alone``: the nDSM without the orthophoto (trees over roofs kept);
- ``lidar 3/m2``: the LAZ thinned at random to about 3 points per square metre (the density the issue's
  target names), seed 0;
- ``lidar unclassified``: the LAZ with every class set to 1, so its ground is filtered from its lowest returns.

Printed: each building's values, then per rule the top, eave and ground-altitude RMSE over every building with
truth, how many the model decided, and the mean sigma it gave. Then the percentile choices on the nDSM and on the LAZ
(the top's: p90, p95, p98; the eave's within the band: p25, p50), which is where engine.heights.surface's
were chosen. The truth is the same LiDAR's, so these are consistency checks of the reading, not of the LiDAR.
"""
from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

import numpy as np

SETS = ("../shared/realworld/ign_bresse", "../shared/realworld/ign_montpellier")
THIN_DENSITY = 3.0  # points per square metre


def laz_of(folder: Path) -> Path:
    return sorted(folder.glob("*.laz"))[0]


def thinned_laz(source: Path, out: Path, density: float | None, unclassified: bool = False) -> Path:
    """A copy of ``source`` thinned at random to ``density`` points per m² (None: all), classes kept or all 1."""
    import laspy

    cloud = laspy.read(str(source))
    keep = np.ones(len(cloud.points), bool)
    if density is not None:
        area = (cloud.header.maxs[0] - cloud.header.mins[0]) * (cloud.header.maxs[1] - cloud.header.mins[1])
        keep = np.random.default_rng(0).random(len(keep)) < density * area / len(keep)
    thinned = laspy.LasData(cloud.header)
    thinned.points = cloud.points[keep]
    if unclassified:
        thinned.classification = np.ones(int(keep.sum()), np.uint8)
    thinned.write(str(out))
    return out


def models(folder: Path, scratch: Path) -> dict:
    """Rule name -> the surface files ``engine.heights.surface.open_surface_model`` takes."""
    laz = laz_of(folder)
    return {"ndsm": {"ndsm": folder / "ndsm_0.5m.tif"}, "ndsm, heights alone": {"ndsm": folder / "ndsm_0.5m.tif"},
            "dsm+dtm": {"dsm": folder / "dsm_0.5m.tif", "dtm": folder / "dtm_0.5m.tif"},
            "lidar": {"lidar": laz},
            "lidar 3/m2": {"lidar": thinned_laz(laz, scratch / f"{folder.name}_thin.laz", THIN_DENSITY)},
            "lidar unclassified": {"lidar": thinned_laz(laz, scratch / f"{folder.name}_unclassified.laz", None,
                                                        unclassified=True)}}


def half_span(polygon, photo) -> float:
    from engine.geo.footprints import rasterise
    from engine.heights.rule import roof_half_span

    pixels = photo.to_pixels(np.asarray(polygon.exterior.coords)[:, :2])
    low, high = np.floor(pixels.min(axis=0)).astype(int), np.ceil(pixels.max(axis=0)).astype(int)
    mask = rasterise(polygon, photo.to_pixels, tuple(low), (high[1] - low[1], high[0] - low[0]))
    return roof_half_span(mask, photo.gsd)


def read_set(folder: Path, scratch: Path, choices=None, only=None) -> list[dict]:
    """Each building's truth and, per rule, its heights (``choices``: percentiles to set on every model;
    ``only``: that rule's model alone)."""
    from engine.geo.footprints import clean_polygon, read_footprints
    from engine.geo.orthophoto import read_orthophoto
    from engine.heights.rule import building_heights
    from engine.heights.surface import open_surface_model

    photo = read_orthophoto(folder / "image.tif")
    truth = {b["name"]: b for b in json.loads((folder / "buildings.json").read_text())["buildings"]}
    polygons = {f.id: clean_polygon(f.geometry)[0] for f in read_footprints(folder / "footprints.geojson", photo.crs,
                                                                            "name")}
    rows = [{"set": folder.name, "id": name, "top": truth[name]["roof_height_p95_m"],
             "eave": truth[name]["eave_height_proxy_m"], "ground": truth[name]["ground_elev_m"],
             "rules": {"default": building_heights(half_span(polygon, photo))}}
            for name, polygon in polygons.items() if truth.get(name, {}).get("height_valid")]
    for rule, files in models(folder, scratch).items():
        if only is not None and rule != only:
            continue
        model = open_surface_model(files, photo.crs, photo.bounds)
        if choices is not None:
            model.percentiles = choices
        for row in rows:
            polygon = polygons[row["id"]]
            row["rules"][rule] = building_heights(half_span(polygon, photo), surface=model.read(polygon, None if rule.endswith("heights alone") else photo))
        model.close()
    return rows


def rmse(values) -> float:
    values = [v for v in values if v is not None]
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else float("nan")


def summary(rows: list[dict]) -> list[dict]:
    found = []
    for rule in rows[0]["rules"]:
        chosen = [(row, row["rules"][rule]) for row in rows]
        surface = [h for _, h in chosen if h.source == "surface"]
        found.append({"rule": rule, "buildings": len(chosen), "surface": len(surface),
                      "top_rmse": rmse([h.ridge - row["top"] for row, h in chosen]),
                      "eave_rmse": rmse([h.eave - row["eave"] for row, h in chosen]),
                      "ground_rmse": rmse([h.base_altitude - row["ground"] for row, h in chosen
                                           if h.base_altitude is not None]),
                      "top_sigma": float(np.mean([h.top_sigma for h in surface])) if surface else None,
                      "eave_sigma": float(np.mean([h.eave_sigma for h in surface])) if surface else None})
    return found


def print_rows(rows: list[dict]) -> None:
    rules = list(rows[0]["rules"])
    print("| set | building | truth top / eave | " + " | ".join(rules) + " |")
    print("| --- | --- | --- | " + " | ".join("---" for _ in rules) + " |")
    for row in rows:
        cells = [f"{h.ridge:.2f} / {h.eave:.2f}" + ("" if h.source == "surface" else f" ({h.source})")
                 for h in row["rules"].values()]
        print(f"| {row['set']} | {row['id']} | {row['top']:.2f} / {row['eave']:.2f} | " + " | ".join(cells) + " |")


def print_summary(found: list[dict]) -> None:
    print("\n| rule | buildings (from the model) | top RMSE m | eave RMSE m | ground altitude RMSE m | mean top / eave "
          "sigma m |")
    print("| --- | --- | --- | --- | --- | --- |")
    for item in found:
        sigma = (f"{item['top_sigma']:.2f} / {item['eave_sigma']:.2f}" if item["top_sigma"] is not None else "-")
        ground = "-" if math.isnan(item["ground_rmse"]) else f"{item['ground_rmse']:.2f}"
        print(f"| {item['rule']} | {item['buildings']} ({item['surface']}) | {item['top_rmse']:.2f} | "
              f"{item['eave_rmse']:.2f} | {ground} | {sigma} |")


def real_sets(paths) -> list[Path]:
    """The folders of ``paths`` that hold a real set (its ``buildings.json``); none of them ends the bench."""
    folders = [Path(folder) for folder in paths if (Path(folder) / "buildings.json").exists()]
    if not folders:
        raise SystemExit(f"none of {list(paths)} holds a buildings.json")
    return folders


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=list(SETS))
    parser.add_argument("--json", help="write the summaries here")
    args = parser.parse_args(argv)
    folders = real_sets(args.sets)
    with tempfile.TemporaryDirectory() as scratch:
        rows = [row for folder in folders for row in read_set(folder, Path(scratch))]
        print_rows(rows)
        found = summary(rows)
        print_summary(found)
        choices = {}
        for rule in ("ndsm", "lidar"):
            print(f"\npercentile choices on the {rule} (top RMSE / eave RMSE, m):")
            for top in (90.0, 95.0, 98.0):
                for eave in (25.0, 50.0):
                    chosen = [row for folder in folders for row in read_set(folder, Path(scratch), (top, eave), rule)]
                    found = next(item for item in summary(chosen) if item["rule"] == rule)
                    choices[f"{rule}: top p{top:g}, eave p{eave:g}"] = found
                    print(f"  top p{top:g}, eave p{eave:g}: {found['top_rmse']:.2f} / {found['eave_rmse']:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"rules": found, "choices": choices}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
