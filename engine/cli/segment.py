"""``python -m engine segment``: the automatic mask of the building at the centre of an image."""
from __future__ import annotations

import argparse

from ..settings import DEVICES, GSD_RANGE, ReconstructSettings
from .common import add_settings

HELP = "write the automatic mask of the building at the centre of an image"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image", help="the aerial image, the building at its centre")
    parser.add_argument("--checkpoint", help="a roof-network checkpoint (default: the bundled one)")
    parser.add_argument("--device", default="cpu", choices=DEVICES)
    parser.add_argument("--gsd", type=float, help="the image's ground sampling distance in metres per pixel "
                                                  f"({GSD_RANGE[0]:g}..{GSD_RANGE[1]:g} unless --force-gsd; default: "
                                                  "a GeoTIFF's or world file's): the building is looked for in the "
                                                  "ground around the image's centre, not the whole image")
    add_settings(parser, ReconstructSettings, "force_gsd")
    parser.add_argument("--out", required=True, help="the mask PNG to write (white on black, the image's size)")


def run(args) -> int:
    from ..core.files import check_output_file
    from ..core.imaging import read_image
    from ..core.masks import write_mask
    from ..nets.checkpoints import load_roofnet
    from ..nets.device import resolve_device
    from ..roof.reading import centre_buildings, scale_note
    from .reconstruct import georeference

    ReconstructSettings(gsd=args.gsd, force_gsd=args.force_gsd)  # checks them
    check_output_file(args.out, "--out")
    device = resolve_device(args.device)
    image = read_image(args.image)
    photo = georeference(args.image, args.force_gsd) if args.gsd is None else None
    gsd = args.gsd if args.gsd is not None else (photo.gsd if photo else None)
    roofnet = load_roofnet(args.checkpoint, device)
    mask = centre_buildings(roofnet, [image], [gsd], [str(args.image)], device)[0].mask
    write_mask(args.out, mask)
    note = scale_note(gsd)
    if note:
        print(f"note: {note}")
    print(f"wrote the mask of the building at the centre of {args.image} to {args.out} "
          f"({int(mask.sum())} of {mask.size} pixels)")
    return 0
