"""``python -m engine batch``: every footprint over a georeferenced orthophoto (a city block)."""
from __future__ import annotations

import sys
from pathlib import Path

from ..settings import BatchRun, BatchSettings
from .common import ProgressBar, add_settings, settings_from

HELP = "reconstruct every footprint over a georeferenced orthophoto (a city block)"


def add_arguments(parser) -> None:
    parser.add_argument("--image", required=True, help="the orthophoto: a GeoTIFF, or a PNG/JPEG with a world file")
    parser.add_argument("--footprints", required=True,
                        help="building footprints: GeoJSON, GeoPackage (.gpkg), Shapefile (.shp) or OpenStreetMap "
                             "(.osm, .pbf)")
    parser.add_argument("--out", required=True, help="the folder to write (re-run to resume)")
    parser.add_argument("--id-field", help="the footprint property that names a building (default: the features' own "
                                           "ids, else the first property such as osm_id or name that names each once)")
    parser.add_argument("--height-field", default="height", help="total height in metres (OSM: height)")
    parser.add_argument("--min-height-field", default="min_height", help="where the building starts (OSM: min_height)")
    parser.add_argument("--roof-height-field", default="roof:height", help="the roof's height (OSM: roof:height)")
    parser.add_argument("--levels-field", default="building:levels", help="storeys (OSM: building:levels)")
    add_settings(parser, BatchSettings, "eave_height", "ridge_height", "storeys", "heights", "height_correction", "sun_azimuth", "sun_elevation", "sun_time", "sun_date", "latitude", "longitude",
                 "view_azimuth", "view_off_nadir", "points", "margin", "skip_edge")
    add_settings(parser, BatchRun, "workers")
    add_settings(parser, BatchSettings, "batch_size")
    add_settings(parser, BatchRun, "limit")
    parser.add_argument("--prune", action="store_true",
                        help="remove the buildings in --out no longer in the footprints (default: a run over fewer "
                             "footprints, or --limit, leaves the others' files and records alone)")
    add_settings(parser, BatchSettings, "pipeline", "checkpoint", "seed")
    add_settings(parser, BatchRun, "device", "force_gsd")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    add_settings(parser, BatchSettings, "mesh", "mesh_formats", "cityjson")
    add_settings(parser, BatchSettings, "ndsm", "dsm", "dtm", "lidar", "heights_above_ground")
    add_settings(parser, BatchSettings, "known_heights")


def run(args) -> int:
    from ..batch import run_batch
    from ..batch.runner import distributed

    settings = settings_from(args, BatchSettings, "points", "seed", "pipeline", "checkpoint", "margin", "eave_height",
                             "ridge_height", "storeys", "mesh", "mesh_formats", "cityjson", "skip_edge", "batch_size", "heights", "height_correction", "sun_azimuth", "sun_elevation", "sun_time", "sun_date", "latitude", "longitude",
                             "view_azimuth", "view_off_nadir", "ndsm", "dsm", "dtm", "lidar", "heights_above_ground",
                             "known_heights", fields={"height": args.height_field, "min_height": args.min_height_field,
                                     "roof_height": args.roof_height_field, "levels": args.levels_field})
    options = settings_from(args, BatchRun, "limit", "workers", "device", "force_gsd")  # checked before any work
    rank, world = distributed()
    if world > 1:
        import torch.distributed as dist

        dist.init_process_group("nccl" if options.device == "cuda" else "gloo")
    try:
        with ProgressBar(desc="buildings", unit="building", disable=args.quiet or rank != 0) as progress:
            manifest = run_batch(args.image, args.footprints, args.out, id_field=args.id_field, settings=settings,
                                 workers=options.workers, limit=options.limit, device=options.device,
                                 force_gsd=options.force_gsd, prune=args.prune, progress=progress)
    finally:
        if world > 1:
            import torch.distributed as dist

            dist.destroy_process_group()
    if rank == 0:
        print_warnings(manifest)
    if rank == 0 and not args.quiet:
        print(ids_summary(manifest))
        print(heights_summary(manifest))
        print(f"{manifest['done']} done ({manifest['resumed']} from an earlier run), {manifest['skipped']} skipped, "
              f"{manifest['failed']} failed in {manifest['seconds']:.1f} s; wrote {Path(args.out) / 'manifest.json'}")
        if manifest["redone"]:
            print(redone_summary(manifest))
        if args.prune:
            print(f"removed {manifest['pruned']} buildings no longer in the footprints (--prune)")
    return 0


def redone_summary(manifest: dict) -> str:
    """One line: how many buildings done by an earlier run were redone, and why (their inputs changed...)."""
    redone = manifest["redone"]
    reasons = ", ".join(f"{why} ({count})" for why, count in sorted(redone.items(), key=lambda item: -item[1]))
    return f"{sum(redone.values())} redone: {reasons}"


def ids_summary(manifest: dict) -> str:
    """One line: where the buildings' ids came from (engine.geo.footprints.choose_ids)."""
    field, source = manifest.get("id_field"), manifest.get("id_from")
    if source == "given":
        return f"ids: from the footprints' {field!r} (--id-field)"
    if source == "detected":
        return f"ids: from the footprints' {field!r}, the first property naming each once (--id-field to choose)"
    if source == "feature":
        return "ids: the footprints' own feature ids"
    return "ids: the footprints' order (building_00000...): no property names each once; give --id-field"


def heights_summary(manifest: dict) -> str:
    """One line: where the buildings' heights came from, and the sun (or why the image gave none)."""
    import collections

    sources = collections.Counter(entry["height_source"] for entry in manifest["buildings"] if entry["height_source"])
    sun = manifest.get("sun") or {}
    line = "heights: " + ", ".join(f"{count} from {source}" for source, count in sorted(sources.items()))
    if sun.get("why"):
        return f"{line} (the image gave none: {sun['why']})"
    if sun.get("azimuth_deg") is not None:
        line += (f"; sun azimuth {sun['azimuth_deg']:.1f} deg (from {sun['azimuth_from']}), elevation "
                 f"{sun['elevation_deg']:.1f} deg (from {sun['elevation_from']})")
    view = manifest.get("view") or {}
    if view.get("why"):
        line += f"; no lean read: {view['why']}"
    elif view.get("azimuth_deg") is not None:
        line += (f"; view azimuth {view['azimuth_deg']:.1f} deg (from {view['azimuth_from']}), off nadir "
                 f"{view['off_nadir_deg']:.1f} deg (from {view['off_nadir_from']})")
    return line


def print_warnings(manifest: dict, shown: int = 10) -> None:
    """The run's plausibility warnings on stderr, and the first ``shown`` of its buildings' (its solid's: a
    flat-roof fallback, a roof the planes explain poorly; its footprint's and heights'), one line each, named
    by the building (all of them are in the manifest)."""
    for warning in manifest["warnings"]:
        print(f"warning: {warning}", file=sys.stderr)
    lines = [f"warning: building {entry['id']}: {warning}" for entry in manifest["buildings"]
             for warning in entry.get("warnings") or ()]
    for line in lines[:shown]:
        print(line, file=sys.stderr)
    if len(lines) > shown:
        print(f"warning: ... and {len(lines) - shown} more (see the buildings' warnings in manifest.json)",
              file=sys.stderr)
