"""``python -m engine train-roof``: train the roof network (mask and roof field from the image)."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..nets.config import RoofNetConfig
from ..training.loss_choices import HEIGHT_LOSSES, HEIGHT_WEIGHTS, SQUARED_HEIGHT_MATCH

HELP = "train the roof network (mask and roof field from the image)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="a prepared dataset of layout version 2 (python -m engine prepare)")
    parser.add_argument("--extra-data", action="append", default=[], metavar="DIR",
                        help="a prepared generated set whose every building joins the training split (repeatable)")
    parser.add_argument("--extra-share", type=float, default=None, metavar="FRACTION",
                        help="the fraction of each batch drawn from --extra-data (default: their share of the buildings)")
    parser.add_argument("--extra-until", type=float, default=1.0, metavar="FRACTION",
                        help="after this fraction of the steps, batches come from --data alone (default 1: never)")
    parser.add_argument("--height-loss", choices=HEIGHT_LOSSES, default="l1",
                        help="the relative height's loss: l1 (the median) or squared (the mean)")
    parser.add_argument("--extra-height-loss", choices=HEIGHT_LOSSES, default=None,
                        help="the relative height's loss on the rows of --extra-data (default: --height-loss)")
    parser.add_argument("--squared-match", type=float, default=SQUARED_HEIGHT_MATCH, metavar="ERROR",
                        help="the relative-height error at which the squared loss's slope equals L1's (default 0.1); "
                             "below it the squared loss pulls less")
    parser.add_argument("--extra-height-weight", choices=HEIGHT_WEIGHTS, default="even",
                        help="the relative height's weight on the rows of --extra-data: even, or rise (each roof's rise "
                             "from eave to top over the generated rows' mean: an error costs what it costs the geometry), "
                             "or capped-rise (the same, at most 1)")
    parser.add_argument("--extra-mask-given", type=float, default=None, metavar="FRACTION",
                        help="the fraction of --extra-data rows whose mask is an input (default: the dataset's 0.5); "
                             "the rest learn the mask, height and slopes from the image alone")
    parser.add_argument("--extra-gradient-cap", type=float, default=None, metavar="RATIO",
                        help="cap the gradient of each batch's generated rows' mean loss at RATIO times that of its "
                             "dataset rows, the two passed apart and weighed by their shares of the rows (default: one "
                             "pass, no cap)")
    parser.add_argument("--init", help="a roof-network checkpoint to fine-tune instead of starting from random weights")
    parser.add_argument("--out", required=True, help="the run folder (state.pt, roofnet.pt, metrics.jsonl)")
    parser.add_argument("--steps", type=int, default=3600)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--resolution", type=int, default=RoofNetConfig.resolution, help="the network's working size")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--resume", action="store_true", help="continue the run in --out where it stopped")
    parser.add_argument("--checkpoint-minutes", type=float, default=5.0)
    parser.add_argument("--validate-minutes", type=float, default=5.0)
    parser.add_argument("--validate-buildings", type=int, default=48, help="0 turns the learning curve off")


def run(args) -> int:
    from ..training.refinement import report_training_end
    from ..training.roofnet import MODEL_FILE, STATE_FILE, train_roofnet

    train_roofnet(args.data, args.out, steps=args.steps, batch_size=args.batch, lr=args.lr, seed=args.seed,
                  device=args.device, resume=args.resume, checkpoint_minutes=args.checkpoint_minutes,
                  validate_minutes=args.validate_minutes, validate_buildings=args.validate_buildings,
                  config=RoofNetConfig(resolution=args.resolution), extra_data=args.extra_data, init=args.init,
                  extra_share=args.extra_share, extra_until=args.extra_until, height_loss=args.height_loss,
                  extra_height_loss=args.extra_height_loss, squared_match=args.squared_match,
                  extra_height_weight=args.extra_height_weight, extra_mask_given=args.extra_mask_given,
                  extra_gradient_cap=args.extra_gradient_cap)
    return report_training_end(Path(args.out) / STATE_FILE, Path(args.out) / MODEL_FILE, "roof network")
