"""``python -m engine prepare``: the training set from a RoofGraphDataset-layout folder."""
from __future__ import annotations

import argparse
import sys

from ..core.camera import CAMERA_MODELS
from ..settings import PrepareSettings
from .common import ProgressBar, add_settings

HELP = "build the training set from a RoofGraphDataset-layout folder"


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--source", required=True, help="RoofGraphDataset folder (dt_roof_image/, dt_roof_label/, res_obj/)")
    parser.add_argument("--out", required=True, help="output folder (buildings/*.npz, index.json, split.json, summary.json)")
    add_settings(parser, PrepareSettings, "points", "size", "workers", "limit", "strict")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def run(args) -> int:
    from ..data.prepare import prepare_dataset

    with ProgressBar(desc="prepare", unit="building", disable=args.quiet, file=sys.stderr) as progress:
        summary = prepare_dataset(args.source, args.out, points=args.points, size=args.size, workers=args.workers,
                                  limit=args.limit, strict=args.strict, progress=progress)
    cameras = summary["cameras"]
    print(f"prepared {summary['prepared']} buildings ({summary['written']} written, {summary['resumed']} resumed), "
          f"skipped {len(summary['skipped'])}, in {summary['seconds']:.0f} s -> {args.out}")
    for model in CAMERA_MODELS:
        c = cameras[model]
        print(f"  {model}: {c['passed']} passed (bbox IoU >= 0.93), mean bbox IoU {c['mean_bbox_iou']:.4f}, "
              f"mean mask IoU {c['mean_mask_iou']:.4f}")
    if summary["skipped"]:
        for item in summary["skipped"][:10]:
            print(f"  skipped {item['name']}: {item['reason']}")
        if len(summary["skipped"]) > 10:
            print(f"  ... and {len(summary['skipped']) - 10} more (see summary.json)")
        if args.strict:
            print(f"error: {len(summary['skipped'])} building(s) skipped and --strict is set", file=sys.stderr)
            return 1
    return 0
