"""``python -m engine train-roof``: train the roof network on a prepared dataset (engine.training.roofnet),
its settings read as ``train`` reads its own."""
from __future__ import annotations

import argparse
from pathlib import Path

from ..training.settings import HEIGHT_WEIGHTS, RoofNetTraining
from .train import TrainingProgress, defaults, report_training_end

HELP = "train the roof network (mask and roof field from the image)"
default = defaults(RoofNetTraining)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="a prepared dataset of layout version 2 (python -m engine prepare)")
    parser.add_argument("--extra-data", action="append", metavar="DIR",
                        help="a prepared generated set whose every building joins the training split (repeatable)")
    parser.add_argument("--extra-share", type=float, metavar="FRACTION",
                        help="the fraction of each batch drawn from --extra-data (default: their share of the buildings)")
    parser.add_argument("--extra-until", type=float, metavar="FRACTION",
                        help="after this fraction of the steps, batches come from --data alone (default 1: never)")
    parser.add_argument("--extra-height-weight", choices=HEIGHT_WEIGHTS,
                        help="the relative height's weight on the rows of --extra-data: even (default), or rise (each "
                             "roof's rise from eave to top over the generated rows' mean: an error costs what it costs "
                             "the geometry)")
    parser.add_argument("--extra-gradient-cap", type=float, metavar="RATIO",
                        help="cap the gradient of each batch's generated rows' mean loss at RATIO times that of its "
                             "dataset rows, the two passed apart and weighed by their shares of the rows (default: one "
                             "pass, no cap)")
    parser.add_argument("--real-data", metavar="DIR",
                        help="real labelled tiles of other imagery, laid out as ../shared/realworld-train (index.csv); "
                             "its held-out sources are never trained on and join the learning curve")
    parser.add_argument("--real-share", type=float, metavar="FRACTION",
                        help="the fraction of each batch that is building crops of --real-data's tiles (default 0)")
    parser.add_argument("--real-user-crops", action="store_true", default=None,
                        help="add --real-data's houses cut as users cut them (centred and off-centre windows 1.6 to "
                             "2.6 times the house, RGB and 16-bit single band) to its building crops")
    parser.add_argument("--negative-share", type=float, metavar="FRACTION",
                        help="the fraction of each batch that is crops with no building at the centre, of "
                             "--real-data's tiles and drawn (noise, grass, road, water); their target is an empty "
                             "mask (default 0)")
    parser.add_argument("--degrade", type=float, metavar="PROBABILITY",
                        help="each row's probability of passing through the sensor degradations (coarser GSD, grey, "
                             "16-bit, JPEG, haze, colour cast: engine.data.degrade) (default 0)")
    parser.add_argument("--init", help="a roof-network checkpoint to fine-tune instead of starting from random weights")
    parser.add_argument("--out", required=True, help="the run folder (state.pt, roofnet.pt, metrics.jsonl)")
    parser.add_argument("--steps", type=int, help=default("steps"))
    parser.add_argument("--batch", type=int, help=default("batch_size"))
    parser.add_argument("--lr", type=float, help=f"the peak learning rate ({default('lr')})")
    parser.add_argument("--resolution", type=int, help="the network's working size (default 112, or --init's)")
    parser.add_argument("--seed", type=int, help=default("seed"))
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--resume", action="store_true", help="continue the run in --out where it stopped")
    parser.add_argument("--checkpoint-minutes", type=float, default=5.0)
    parser.add_argument("--validate-minutes", type=float, help=default("validate_minutes"))
    parser.add_argument("--validate-buildings", type=int, help=f"0 turns the learning curve off "
                                                               f"({default('validate_buildings')})")


def settings(args) -> dict:
    """The settings the command line names (those it leaves out are not in it)."""
    named = {"data": args.data, "extra_data": args.extra_data, "extra_share": args.extra_share,
             "extra_until": args.extra_until, "extra_height_weight": args.extra_height_weight,
             "extra_gradient_cap": args.extra_gradient_cap, "real_data": args.real_data,
             "real_share": args.real_share, "real_user_crops": args.real_user_crops, "negative_share": args.negative_share, "degrade": args.degrade,
             "init": args.init, "steps": args.steps,
             "batch_size": args.batch, "lr": args.lr, "seed": args.seed, "validate_minutes": args.validate_minutes,
             "validate_buildings": args.validate_buildings}
    if args.resolution is not None:
        from ..nets.roofnet import RoofNetConfig

        named["network"] = RoofNetConfig(resolution=args.resolution)
    return {name: value for name, value in named.items() if value is not None}


def run(args) -> int:
    from ..training.roofnet import MODEL_FILE, train_roofnet

    with TrainingProgress(desc="train roof network") as progress:
        train_roofnet(args.out, settings(args), resume=args.resume, device=args.device,
                      checkpoint_minutes=args.checkpoint_minutes, progress=progress)
    return report_training_end(Path(args.out), MODEL_FILE, "roof network")
