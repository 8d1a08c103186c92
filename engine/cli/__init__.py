"""``python -m engine reconstruct | prepare | train | evaluate``.

Bad input ends with one line on stderr naming the input and the fix, exit
status 2, and nothing written.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from ..errors import EngineError
from ..geo.heights import add_height_arguments

COMMANDS = {
    "reconstruct": (__name__, "reconstruct an image (and its mask) into a building point cloud (PLY)"),
    "prepare": ("engine.data.prepare", "build the training set from a RoofGraphDataset-layout folder"),
    "train": ("engine.training.refinement", "train a model on a prepared dataset"),
    "evaluate": ("engine.training.evaluate", "score a checkpoint on a prepared dataset"),
    "train-roof": ("engine.training.roofnet", "train the roof network (mask and roof field from the image)"),
    "segment": ("engine.roof.reading", "write the automatic mask of the building at the centre of an image"),
    "batch": ("engine.batch", "reconstruct every footprint over a georeferenced orthophoto (a city block)"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image", help="the aerial image (JPEG or PNG)")
    parser.add_argument("--mask", help="the building's footprint mask, white on black, same size as the image "
                                       "(default: found by the roof network)")
    parser.add_argument("--checkpoint", help="a model checkpoint (default: the bundled model)")
    parser.add_argument("--roof-checkpoint", help="a roof-network checkpoint (default: the bundled one)")
    parser.add_argument("--roof", choices=["network", "hip"], default="network",
                        help="where the start's roof comes from: read from the image (default) or the mask's hip rule")
    parser.add_argument("--points", type=int, default=10000)
    parser.add_argument("--sampler", choices=["ddpm", "ddim"], help="default: the checkpoint's")
    parser.add_argument("--steps", type=int, help="DDIM steps (default: the checkpoint's)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--gsd", type=float, help="ground sampling distance in metres per pixel: output in metres")
    add_height_arguments(parser)
    parser.add_argument("--out", required=True, help="the PLY file to write")
    parser.add_argument("--mesh-out", help="also write the building's LoD2 solid: .obj, .ply or .glb (faces labelled "
                                           "ground, wall, roof)")
    parser.add_argument("--cityjson-out", help="also write the solid as CityJSON 2.0 (LoD2, semantic surfaces)")


def run(args) -> int:
    from tqdm import tqdm

    from ..core.files import write_ply
    from ..pipeline import reconstruct

    if args.mesh_out:
        from ..lod2.export import MESH_FORMATS

        if not args.mesh_out.lower().endswith(MESH_FORMATS):
            raise EngineError(f"--mesh-out {args.mesh_out}: name the mesh file .obj, .ply or .glb")
    bars = []  # made at the first step, so that an input refused before it leaves one error line alone

    def progress(step, total):
        if not bars:
            bars.append(tqdm(desc="reverse diffusion", unit="step", total=total))
        bars[0].update(step - bars[0].n)

    gsd = args.gsd if args.gsd is not None else georeferenced_gsd(args.image)
    args.gsd = gsd
    try:
        result = reconstruct(args.image, mask=args.mask, gsd=gsd, checkpoint=args.checkpoint,
                             roof_checkpoint=args.roof_checkpoint, points=args.points, sampler=args.sampler,
                             steps=args.steps, seed=args.seed, device=args.device, roof=args.roof,
                             eave_height=args.eave_height, ridge_height=args.ridge_height, storeys=args.storeys,
                             progress=progress)
    finally:
        for bar in bars:
            bar.close()
    write_ply(args.out, result.points, {"height": result.heights}, comments=ply_comments(result.settings))
    units = "metres" if args.gsd else "source pixels"
    print(f"wrote {len(result.points)} points to {args.out} (building frame, {units}; "
          f"{result.settings['sampler']} {result.settings['steps']} steps, seed {args.seed})")
    if args.mesh_out or args.cityjson_out:
        write_solid_outputs(result, args.mesh_out, args.cityjson_out, units)
    return 0


def georeferenced_gsd(image) -> float | None:
    """The GSD of an image that carries a georeference (a world file beside it, or a GeoTIFF), else None."""
    from pathlib import Path

    from ..geo.orthophoto import read_orthophoto, world_file

    path = Path(image)
    if world_file(path) is None and path.suffix.lower() not in (".tif", ".tiff"):
        return None
    try:
        return read_orthophoto(path).gsd
    except EngineError:
        return None  # not georeferenced after all: pixel units, as without --gsd


def ply_comments(settings: dict) -> list[str]:
    """What a PLY's numbers mean: its units and, in metres, the heights used and where they came from."""
    from ..geo.heights import PIXEL_UNITS_NOTE

    if settings.get("gsd") is None:
        return [PIXEL_UNITS_NOTE]
    return [f"units: metres (ground sampling distance {settings['gsd']:g} m per pixel)",
            f"heights: base {settings['base_height']:.3f} m, eave {settings['eave_height']:.3f} m, "
            f"top {settings['top_height']:.3f} m (from {settings['height_source']})"]


def write_solid_outputs(result, mesh_out, cityjson_out, units: str) -> None:
    """The LoD2 solid of a reconstruction, written as a mesh and/or CityJSON; its warnings go to stderr."""
    from pathlib import Path

    from ..lod2.cityjson import write_cityjson
    from ..lod2.export import write_mesh
    from ..lod2.solid import solid_from_reconstruction

    solid = solid_from_reconstruction(result)
    for warning in solid.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    summary = f"{len(solid.faces)} triangles, {len(solid.planes)} roof planes"
    if mesh_out:
        write_mesh(solid, mesh_out)
        print(f"wrote the building solid to {mesh_out} ({summary})")
    if cityjson_out:
        write_cityjson({Path(cityjson_out).name.split(".")[0]: solid}, cityjson_out, units=units)
        print(f"wrote CityJSON to {cityjson_out} ({summary})")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m engine", description="AIM2PC: aerial image to building point cloud")
    commands = parser.add_subparsers(dest="command", required=True)
    modules = {}
    for name, (module_name, help_text) in COMMANDS.items():
        module = sys.modules[__name__] if module_name == __name__ else importlib.import_module(module_name)
        modules[name] = module
        module.add_arguments(commands.add_parser(name, help=help_text, description=help_text))
    args = parser.parse_args(argv)
    return exit_status(lambda: modules[args.command].run(args), EngineError, "interrupted")


def exit_status(command, errors, interrupted: str) -> int:
    """``command()``'s exit status; one of ``errors`` (bad input, told in one line) ends it instead with that
    line on stderr and status 2, Ctrl-C with ``interrupted`` on stderr and status 130 (for this command line
    and the add-on's generator)."""
    try:
        return command()
    except errors as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(interrupted, file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
