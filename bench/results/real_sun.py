"""The image's heights on the real sets under a swept sun, against the LiDAR truth and against the default.

    python -m bench.results.real_sun [--sets ../shared/realworld/ign_bresse ../shared/realworld/ign_montpellier]
        [--elevations 30 40 50 60] [--azimuth-offsets -20 0 20] [--height-correction learned none]
        [--json OUT.json]

Per set (its ``buildings.json``: ``roof_height_p95_m`` the top, ``eave_height_proxy_m`` the eave, buildings with
``height_valid``), ``python -m engine batch`` is run as a user runs it: once with ``--heights default`` (the
baseline), once under the sun solved from the set's LiDAR (``SOLVED_SUNS``, from ``../shared/realworld/README.md``)
and once under every plausible sun of the sweep (each elevation and the highest the sun reaches at the place, its
noon at the June solstice, 90 - |latitude - 23.44|; the solved azimuth moved by each offset, and the azimuth left
to the image's shadows), with each ``--height-correction``. Then the sun that ``engine.heights.surface_sun`` solves
from each of the set's surface models (nDSM, DSM + DTM, LAZ) against the README's. Printed: per run the top and eave RMSE against the truth, the default's, how many
buildings the image decided, and per building which rule decided and why (its record's ``height_reason``); then the
targets: never worse than the default (top RMSE) on any set for any sun, the solved sun's top RMSE over both sets
together (at most 2.0 m), and the image's sigmas' coverage (the share of truths within one sigma of what the image
read, over every run and building it decided).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import tempfile
from pathlib import Path

from bench.results.real_heights import SETS, real_sets

SOLVED_SUNS = {"ign_bresse": (124.0, 48.0), "ign_montpellier": (132.0, 52.0)}  # the README's, from the LiDAR
TOP_TARGET_M = 2.0
TROPIC_DEG = 23.44  # the sun's declination at the June solstice


def run_batch(folder: Path, out: Path, extra: list[str]) -> list[dict]:
    """``engine batch`` on the set with ``extra`` arguments: the manifest's building records."""
    from engine.cli import main

    arguments = ["batch", "--image", str(folder / "image.tif"), "--footprints", str(folder / "footprints.geojson"),
                 "--out", str(out), "--quiet", "--workers", "1", *extra]
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()) as errors:
        status = main(arguments)
    if status:
        raise SystemExit(f"batch {' '.join(extra)} on {folder} failed: {errors.getvalue().strip()}")
    return json.loads((out / "manifest.json").read_text())["buildings"]


def scored(records: list[dict], truth: dict) -> dict:
    """Top and eave RMSE over the buildings with truth, and per building what decided."""
    rows = [(record, truth[record["id"]]) for record in records if record["id"] in truth and record["status"] == "done"]

    def rmse(key, truth_key):
        return math.sqrt(sum((r[key] - t[truth_key]) ** 2 for r, t in rows) / len(rows))

    return {"top_rmse": rmse("top_height", "roof_height_p95_m"), "eave_rmse": rmse("eave_height", "eave_height_proxy_m"),
            "image": sum(r["height_source"] == "image" for r, _ in rows),
            "buildings": [{"id": r["id"], "source": r["height_source"], "reason": r["height_reason"],
                           "top": r["top_height"], "top_sigma": r["top_sigma"], "true_top": t["roof_height_p95_m"],
                           "eave": r["eave_height"], "eave_sigma": r["eave_sigma"],
                           "true_eave": t["eave_height_proxy_m"]} for r, t in rows]}


def sweep(folder: Path, scratch: Path, elevations, offsets, corrections) -> list[dict]:
    truth = {b["name"]: b for b in json.loads((folder / "buildings.json").read_text())["buildings"]
             if b.get("height_valid")}
    azimuth, elevation = SOLVED_SUNS[folder.name]
    latitude = json.loads((folder / "buildings.json").read_text())["buildings"][0]["centroid_lonlat"][1]
    highest = math.floor(90.0 - abs(latitude - TROPIC_DEG))
    elevations = sorted({float(e) for e in elevations if e <= highest} | {float(highest)})
    default = scored(run_batch(folder, scratch / "default", ["--heights", "default"]), truth)
    suns = [("solved", azimuth, elevation)] + [("swept", (azimuth + offset) % 360.0, float(e))
                                               for e in elevations for offset in offsets] + \
        [("azimuth from the image", None, float(e)) for e in elevations]
    runs = []
    for correction in corrections:
        for kind, sun_azimuth, sun_elevation in suns:
            out = scratch / f"{correction}_{sun_azimuth}_{sun_elevation:g}"
            given = ["--sun-azimuth", f"{sun_azimuth:g}"] if sun_azimuth is not None else []
            found = scored(run_batch(folder, out, [*given, "--sun-elevation", f"{sun_elevation:g}",
                                                   "--height-correction", correction]), truth)
            runs.append({"set": folder.name, "sun": kind, "azimuth": sun_azimuth, "elevation": sun_elevation,
                         "correction": correction, "default_top_rmse": default["top_rmse"],
                         "default_eave_rmse": default["eave_rmse"], **found})
    return runs


def surface_suns(folder: Path) -> list[dict]:
    """The sun each of the set's surface models solves (``engine.heights.surface_sun.model_sun``)."""
    from engine.geo.orthophoto import read_orthophoto
    from engine.heights.surface import open_surface_model
    from engine.heights.surface_sun import model_sun

    photo = read_orthophoto(folder / "image.tif")
    found = []
    for name, files in (("nDSM", {"ndsm": folder / "ndsm_0.5m.tif"}),
                        ("DSM + DTM", {"dsm": folder / "dsm_0.5m.tif", "dtm": folder / "dtm_0.5m.tif"}),
                        ("LAZ", {"lidar": sorted(folder.glob("*.laz"))[0]})):
        model = open_surface_model(files, photo.crs, photo.bounds)
        try:
            fit = model_sun(model, photo)
        finally:
            model.close()
        found.append({"set": folder.name, "model": name, "azimuth": fit.azimuth_deg, "elevation": fit.elevation_deg,
                      "score": fit.score, "rival_score": fit.rival_score, "reason": fit.reason})
    return found


def print_surface_suns(found: list[dict]) -> None:
    print("\n| set | surface model | sun solved (azimuth / elevation) | README's | score (best 12 deg of elevation "
          "away) |")
    print("| --- | --- | --- | --- | --- |")
    for item in found:
        azimuth, elevation = SOLVED_SUNS[item["set"]]
        sun = (f"{item['azimuth']:g} / {item['elevation']:g}" if item["reason"] is None
               else f"refused: {item['reason'].split(': give')[0]}")
        rival = f" ({item['rival_score']:.3f})" if item["rival_score"] is not None else ""
        print(f"| {item['set']} | {item['model']} | {sun} | {azimuth:g} / {elevation:g} | {item['score']:.3f}{rival} |")


def print_runs(runs: list[dict]) -> None:
    print("| set | sun | correction | top RMSE m (default) | eave RMSE m (default) | image | per building: rule, "
          "top m (true) |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for run in runs:
        cells = "; ".join(f"{b['id']} {b['source']} {b['top']:.1f} ({b['true_top']:.1f})" for b in run["buildings"])
        azimuth = "image" if run["azimuth"] is None else f"{run['azimuth']:g}"
        print(f"| {run['set']} | {run['sun']} {azimuth}/{run['elevation']:g} | {run['correction']} | "
              f"{run['top_rmse']:.2f} ({run['default_top_rmse']:.2f}) | {run['eave_rmse']:.2f} "
              f"({run['default_eave_rmse']:.2f}) | {run['image']}/{len(run['buildings'])} | {cells} |")


def print_reasons(runs: list[dict]) -> None:
    """Why the image did not decide, counted over every run and building."""
    counts: dict = {}
    for run in runs:
        for building in run["buildings"]:
            if building["source"] != "image":
                reason = " ".join((building["reason"] or "-").split(" (")[0].split(":")[0].split()[:7])
                counts[reason] = counts.get(reason, 0) + 1
    print("\nwhy the image did not decide (buildings over every run):")
    for reason, count in sorted(counts.items(), key=lambda item: -item[1]):
        print(f"  {count:4d}  {reason}")


def print_targets(runs: list[dict]) -> None:
    print()
    for correction in sorted({run["correction"] for run in runs}):
        mine = [run for run in runs if run["correction"] == correction]
        worse = [run for run in mine if run["top_rmse"] > run["default_top_rmse"] + 1e-9]
        solved = [b for run in mine if run["sun"] == "solved" for b in run["buildings"]]
        solved_top = math.sqrt(sum((b["top"] - b["true_top"]) ** 2 for b in solved) / len(solved))
        read = [b for run in mine for b in run["buildings"] if b["source"] == "image"]
        within = {key: sum(abs(b[key] - b[f"true_{key}"]) <= b[f"{key}_sigma"] for b in read) for key in ("top", "eave")}
        print(f"correction {correction}: worse than the default in {len(worse)} of {len(mine)} runs"
              + (" (" + ", ".join(f"{r['set']} {r['azimuth'] if r['azimuth'] is None else round(r['azimuth'])}/"
                                  f"{r['elevation']:g}: {r['top_rmse']:.2f} > "
                                  f"{r['default_top_rmse']:.2f}" for r in worse) + ")" if worse else "")
              + f"; solved sun, both sets: top RMSE {solved_top:.2f} m (target <= {TOP_TARGET_M}) over "
                f"{len(solved)} buildings, {sum(b['source'] == 'image' for b in solved)} from the image; "
                f"sigma coverage over {len(read)} image readings: top {within['top'] / max(len(read), 1):.0%}, "
                f"eave {within['eave'] / max(len(read), 1):.0%} (one sigma: 68% if it means what it says)")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", nargs="+", default=list(SETS))
    parser.add_argument("--elevations", nargs="+", type=float, default=[30.0, 40.0, 50.0, 60.0])
    parser.add_argument("--azimuth-offsets", nargs="+", type=float, default=[-20.0, 0.0, 20.0])
    parser.add_argument("--height-correction", nargs="+", default=["learned", "none"], choices=["learned", "none"])
    parser.add_argument("--json", help="write every run here")
    args = parser.parse_args(argv)
    folders = real_sets(args.sets)
    with tempfile.TemporaryDirectory() as scratch:
        runs = [run for folder in folders
                for run in sweep(folder, Path(scratch) / folder.name, args.elevations, args.azimuth_offsets,
                                 args.height_correction)]
    suns = [item for folder in folders for item in surface_suns(folder)]
    print_runs(runs)
    print_reasons(runs)
    print_targets(runs)
    print_surface_suns(suns)
    if args.json:
        Path(args.json).write_text(json.dumps({"runs": runs, "surface_suns": suns}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
