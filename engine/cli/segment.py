"""``python -m engine segment``: the automatic mask of the building at the centre of an image."""
from __future__ import annotations

import argparse

from ..settings import DEVICES

HELP = "write the automatic mask of the building at the centre of an image"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image", help="the aerial image, the building at its centre")
    parser.add_argument("--checkpoint", help="a roof-network checkpoint (default: the bundled one)")
    parser.add_argument("--device", default="cpu", choices=DEVICES)
    parser.add_argument("--out", required=True, help="the mask PNG to write (white on black, the image's size)")


def run(args) -> int:
    from ..core.imaging import letterbox_image, read_image
    from ..core.masks import write_mask
    from ..nets.device import resolve_device
    from ..nets.checkpoints import load_roofnet
    from ..roof.reading import read_roofs, source_mask

    device = resolve_device(args.device)
    image = read_image(args.image)
    roofnet = load_roofnet(args.checkpoint, device)
    square, letterbox = letterbox_image(image)
    (reading,) = read_roofs(roofnet, [square], None, [str(args.image)], device)
    mask = source_mask(reading, letterbox)
    write_mask(args.out, mask)
    print(f"wrote the mask of the building at the centre of {args.image} to {args.out} "
          f"({int(mask.sum())} of {mask.size} pixels)")
    return 0
