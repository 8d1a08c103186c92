"""``python -m engine evaluate``: score a checkpoint on a prepared dataset."""
from __future__ import annotations

import argparse
import json

from ..settings import EvaluateSettings
from .common import ProgressBar, add_settings

HELP = "score a checkpoint on a prepared dataset"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="a prepared dataset (python -m engine prepare)")
    parser.add_argument("--checkpoint", help="default: the bundled model")
    add_settings(parser, EvaluateSettings, "split", "limit", "points", "sampler", "steps", "seed", "device", "batch",
                 "start_t", "start_noise", "roof", "masks")
    parser.add_argument("--roof-checkpoint", help="a roof-network checkpoint (default: the bundled one)")
    parser.add_argument("--out", required=True, help="metrics.json to write")


def run(args) -> int:
    from ..core.files import atomic_path
    from ..training.evaluate import evaluate

    with ProgressBar(desc="evaluate", unit="building") as progress:
        report = evaluate(args.data, args.checkpoint, args.split, args.limit, args.points, args.sampler, args.steps,
                          args.seed, args.device, args.batch, progress=progress, start_t=args.start_t,
                          start_noise=args.start_noise, roof=args.roof, masks=args.masks,
                          roof_checkpoint=args.roof_checkpoint)
    with atomic_path(args.out) as temporary:
        temporary.write_text(json.dumps(report, indent=1))
    summary = "  ".join(f"{name}: F@0.001 {report[name]['f_0.001']:.3f} CD {report[name]['cd'] * 1e3:.3f}e-3 "
                        f"F@0.02 {report[name]['f_0.02']:.3f}" for name in report["rows"])
    if "mask_iou" in report:
        summary += f"  mask IoU: mean {report['mask_iou']['mean']:.3f}, p10 {report['mask_iou']['p10']:.3f}"
    print(f"{report['buildings']} buildings, {args.points} points, {report['settings']['sampler']} "
          f"{report['settings']['steps']} steps, seed {args.seed}: {summary}")
    return 0
