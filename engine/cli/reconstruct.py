"""``python -m engine reconstruct``: one image (and its mask) into a building point cloud (PLY)."""
from __future__ import annotations

import argparse
import sys

from ..errors import EngineError
from ..settings import BatchSettings, ReconstructSettings, SettingError
from .common import ProgressBar, add_settings, settings_from

HELP = "reconstruct an image (and its mask) into a building point cloud (PLY)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image", help="the aerial image (JPEG or PNG)")
    parser.add_argument("--mask", help="the building's footprint mask, white on black, same size as the image "
                                       "(default: found by the roof network)")
    parser.add_argument("--pipeline", help="a pipeline folder, every model in it (as ReconstructionPipeline."
                                           "save_pretrained writes one; default: the shipped engine/models/aim2pc/)")
    parser.add_argument("--checkpoint", help="a refinement checkpoint in place of the pipeline's (default: its own)")
    parser.add_argument("--roof-checkpoint", help="a roof-network checkpoint in place of the pipeline's (default: its "
                                                  "own)")
    add_settings(parser, ReconstructSettings, "roof", "points", "sampler", "steps", "seed", "device", "gsd",
                 "force_gsd", "eave_height", "ridge_height", "storeys", "heights", "height_correction", "sun_azimuth", "sun_elevation", "sun_time",
                 "sun_date", "latitude", "longitude")
    # the surface model, named as batch's (engine.heights.surface): the image must be georeferenced
    add_settings(parser, BatchSettings, "ndsm", "dsm", "dtm", "lidar", "heights_above_ground")
    parser.add_argument("--out", required=True, help="the PLY file to write")
    parser.add_argument("--mesh-out", help="also write the building's LoD2 solid: .obj, .ply or .glb (faces labelled "
                                           "ground, wall, roof)")
    parser.add_argument("--cityjson-out", help="also write the solid as CityJSON 2.0 (LoD2, semantic surfaces; in the "
                                               "image's CRS when it is a GeoTIFF or has a world file)")


def run(args) -> int:
    from ..core.files import staged, write_ply
    from ..heights.surface import open_surface_model, surface_files
    from ..pipeline import reconstruct
    from ..settings import check_surface_model
    from ..roof.reading import scale_note

    names = ("roof", "points", "sampler", "steps", "seed", "device", "gsd", "force_gsd", "eave_height",
             "ridge_height", "storeys", "heights", "height_correction", "sun_azimuth", "sun_elevation", "sun_time",
             "sun_date", "latitude", "longitude")
    try:  # every option checked before any file is read
        settings_from(args, ReconstructSettings, *names)
    except SettingError as error:
        if not (error.setting == "gsd" and args.gsd is None):  # a georeferenced image may give it (below)
            raise
    check_surface_model(args)
    files = surface_files(args.ndsm, args.dsm, args.dtm, args.lidar)
    outputs = check_outputs(args, files)
    photo = georeference(args.image, args.force_gsd)
    if files and photo is None:
        raise EngineError(f"{args.image} is not georeferenced, so --{next(iter(files))} cannot be laid on it: give "
                          f"the image as a GeoTIFF, or put its world file (.tfw, .jgw, .pgw) beside it")
    gsd = args.gsd if args.gsd is not None else (photo.gsd if photo else None)
    args.gsd = gsd
    sun = given_sun_of(args, photo)
    surface = open_surface_model(files, photo.crs, photo.bounds) if files else None
    try:
        with ProgressBar(desc="reverse diffusion", unit="step") as progress:
            result = reconstruct(args.image, mask=args.mask, gsd=gsd, pipeline_folder=args.pipeline,
                                 checkpoint=args.checkpoint, roof_checkpoint=args.roof_checkpoint,
                                 points=args.points, sampler=args.sampler, steps=args.steps, seed=args.seed,
                                 device=args.device, roof=args.roof, eave_height=args.eave_height,
                                 ridge_height=args.ridge_height, storeys=args.storeys, force_gsd=args.force_gsd,
                                 heights=args.heights, sun=sun, height_correction=args.height_correction,
                                 surface=surface, photo=photo, progress=progress)
    finally:
        if surface is not None:
            surface.close()
    for warning in plausibility_warnings(result.settings):
        print(f"warning: {warning}", file=sys.stderr)
    note = scale_note(gsd) if args.mask is None else None  # a given mask needs no scale to be found
    if note:
        print(f"note: {note}")
    units = "metres" if args.gsd else "source pixels"
    solid = solid_of(result) if args.mesh_out or args.cityjson_out else None
    with staged(*outputs.values()) as paths:  # all the outputs or, on any error, none
        written = dict(zip(outputs, paths))
        write_ply(written["out"], result.points, {"height": result.heights}, comments=ply_comments(result.settings))
        if solid is not None:
            write_solid_outputs(result, solid, written.get("mesh_out"), written.get("cityjson_out"), units, photo,
                                args.heights_above_ground)
    if args.gsd:
        print(heights_line(result.settings))
    print(f"wrote {len(result.points)} points to {args.out} (building frame, {units}; "
          f"{result.settings['sampler']} {result.settings['steps']} steps, seed {args.seed})")
    if solid is not None:
        summary = f"{len(solid.faces)} triangles, {len(solid.planes)} roof planes"
        if args.mesh_out:
            print(f"wrote the building solid to {args.mesh_out} ({summary})")
        if args.cityjson_out:
            print(f"wrote CityJSON to {args.cityjson_out} ({summary})")
    return 0


def given_sun_of(settings, photo):
    """The sun the options give (``settings``: the parsed flags, named as ReconstructSettings' fields;
    ``engine.heights.sun.given_sun``), the place for --sun-time from a georeferenced image's centre when
    --latitude and --longitude are not given, the rest from a GeoTIFF's metadata."""
    from ..heights.sun import given_sun

    if photo is None:
        return given_sun(settings)
    left, bottom, right, top = photo.bounds
    return given_sun(settings, photo.crs, ((left + right) / 2.0, (bottom + top) / 2.0), photo.metadata)


def heights_line(settings: dict) -> str:
    """Which rule gave the heights, with the uncertainty of a reading or why the image gave none."""
    line = (f"heights: eave {settings['eave_height']:.2f} m, top {settings['top_height']:.2f} m from "
            f"{settings['height_source']}")
    if settings.get("height_cues"):
        line += f" ({settings['height_cues']})"
    if settings.get("eave_sigma") is not None:
        line += f" (± {settings['eave_sigma']:.2f} m and ± {settings['top_sigma']:.2f} m)"
    if settings.get("height_reason"):
        line += f"; the image gave none: {settings['height_reason']}"
    if settings.get("roof_source") == "surface":
        line += "; the roof as the surface model measured it"
    if settings.get("base_altitude") is not None:
        line += f"; ground altitude {settings['base_altitude']:.2f} m"
    return line


def check_outputs(args, surface: dict | None = None) -> dict:
    """The outputs asked for (flag's name -> path), refused in one line before any work if one cannot be
    written: a mesh name without its format, two outputs on one file, an output that is an input (the image, its
    mask, a checkpoint, a ``surface`` model file: role -> path), a folder that cannot be written."""
    from pathlib import Path

    from ..core.files import check_output_file, refuse_inputs_as_output
    from ..geo.orthophoto import world_file
    from ..lod2.export import MESH_FORMATS

    if args.mesh_out and not args.mesh_out.lower().endswith(MESH_FORMATS):
        raise EngineError(f"--mesh-out {args.mesh_out}: name the mesh file .obj, .ply or .glb")
    outputs = {name: Path(getattr(args, name)) for name in ("out", "mesh_out", "cityjson_out") if getattr(args, name)}
    flags = {name: "--" + name.replace("_", "-") for name in outputs}
    seen = {}
    for name, path in outputs.items():
        if path.absolute() in seen:
            raise EngineError(f"{flags[name]} {path} is also {flags[seen[path.absolute()]]}: give each output "
                              f"its own file")
        seen[path.absolute()] = name
        refuse_inputs_as_output(path, {"image": args.image, "image's world file": world_file(Path(args.image)),
                                       "mask": args.mask, "checkpoint": args.checkpoint,
                                       "roof checkpoint": args.roof_checkpoint,
                                       **{f"--{role} file": path for role, path in (surface or {}).items()}},
                                 flags[name])
        check_output_file(path, flags[name])
    return outputs


def georeference(image, force_gsd: bool = False):
    """The Orthophoto (transform, CRS, GSD) of an image that carries a georeference (a world file beside it,
    or a GeoTIFF), else None; a pixel size outside the plausible range (engine.settings.check_gsd) is refused
    naming the image."""
    from pathlib import Path

    from ..geo.orthophoto import NotFiniteGeoreference, read_orthophoto, world_file
    from ..settings import check_gsd

    path = Path(image)
    if world_file(path) is None and path.suffix.lower() not in (".tif", ".tiff"):
        return None
    try:
        photo = read_orthophoto(path)
    except NotFiniteGeoreference:
        raise
    except EngineError:
        return None  # not georeferenced after all: pixel units, as without --gsd
    try:
        check_gsd(photo.gsd, force_gsd)
    except SettingError as error:
        raise EngineError(f"{image}: its georeference's pixel size {error.problem}") from None
    return photo


def plausibility_warnings(settings: dict) -> list[str]:
    """What looks wrong in a reconstruction's GSD and heights (engine.settings.PLAUSIBLE_GSD,
    engine.heights.rule.PLAUSIBLE_HEIGHTS); the outputs are written all the same."""
    from ..heights.rule import Heights, implausible_heights
    from ..settings import implausible_gsd

    if settings.get("gsd") is None:
        return []
    heights = Heights(settings["eave_height"], settings["top_height"], settings["base_height"])
    return implausible_gsd(settings["gsd"]) + implausible_heights(heights)


def ply_comments(settings: dict) -> list[str]:
    """What a PLY's numbers mean: its units and, in metres, the heights used and where they came from."""
    from ..heights.rule import PIXEL_UNITS_NOTE

    if settings.get("gsd") is None:
        return [PIXEL_UNITS_NOTE]
    return [f"units: metres (ground sampling distance {settings['gsd']:g} m per pixel)",
            f"heights: base {settings['base_height']:.3f} m, eave {settings['eave_height']:.3f} m, "
            f"top {settings['top_height']:.3f} m (from {settings['height_source']})"] + (
        [f"ground altitude: {settings['base_altitude']:.3f} m"] if settings.get("base_altitude") is not None else [])


def solid_of(result):
    """The LoD2 solid of a reconstruction; its warnings go to stderr."""
    from ..lod2.solid import solid_from_reconstruction

    solid = solid_from_reconstruction(result)
    for warning in solid.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return solid


def write_solid_outputs(result, solid, mesh_out, cityjson_out, units: str, photo=None,
                        heights_above_ground: bool = False) -> None:
    """A reconstruction's solid written as a mesh and/or CityJSON (in ``photo``'s CRS when the image is
    georeferenced, its z altitudes where a surface model gave the ground's, unless ``heights_above_ground``;
    named by the file the user gave: staged paths keep it)."""
    from pathlib import Path

    from ..lod2.cityjson import height_attributes, reference_system_url, write_cityjson
    from ..lod2.export import write_mesh

    if mesh_out:
        write_mesh(solid, mesh_out)
    if cityjson_out:
        name = Path(cityjson_out).name.split(".")[0]
        options = {"attributes": {name: height_attributes(result.settings)}} if units == "metres" else {}
        placed = solid
        if photo is not None and units == "metres":
            placed = in_crs(solid, photo, float(result.units_per_pixel))
            options["reference_system"] = reference_system_url(photo.crs)
            altitude = result.settings.get("base_altitude")
            if altitude is not None and not heights_above_ground:
                options["offset"] = (0.0, 0.0, float(altitude))
        write_cityjson({name: placed}, cityjson_out, units=units, **options)


def in_crs(solid, photo, units_per_pixel: float):
    """A solid of the whole image (x = column, y = -row, in units of ``units_per_pixel``) moved into the
    image's CRS through its transform."""
    a, _, c, _, e, f = photo.transform  # north up (read_orthophoto checks)
    return solid.moved((a / units_per_pixel, -e / units_per_pixel), (c, f))
