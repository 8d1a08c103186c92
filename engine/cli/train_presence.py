"""``python -m engine train-presence``: give a roof network its presence head and operating point
(engine.training.presence), so that ``segment`` and ``reconstruct`` refuse photos with no building."""
from __future__ import annotations

import argparse
import json

HELP = "train a roof network's presence head (refuses images with no building)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="a prepared dataset (python -m engine prepare): its training "
                                                      "split is trained on, its validation split sets the threshold")
    parser.add_argument("--real-data", required=True, metavar="DIR",
                        help="real labelled tiles laid out as ../shared/realworld-train (index.csv): their crops "
                             "with and without a building; the held-out sources set the threshold")
    parser.add_argument("--roof-checkpoint", help="the roof network to give a head (default the bundled one); its "
                                                  "mask and roof are kept as they are")
    parser.add_argument("--out", required=True, help="the folder for roofnet.pt, the network with its head")
    parser.add_argument("--seed", type=int, default=0)


def run(args) -> int:
    from ..core.files import check_output_folder, refuse_inputs_as_output
    from ..errors import EngineError
    from ..training.presence import train_presence
    from ..training.settings import RANGES

    lowest, highest, _ = RANGES["seed"]  # the trainers' bound
    if not lowest <= args.seed <= highest:
        raise EngineError(f"--seed {args.seed} is out of range: give a whole number from {lowest} to {highest}")
    check_output_folder(args.out, f"--out {args.out}")
    refuse_inputs_as_output(args.out, {"roof network": args.roof_checkpoint}, "--out", folder=True)
    figures = train_presence(args.out, args.data, args.real_data, args.roof_checkpoint, args.seed)
    print(json.dumps(figures, indent=1))
    return 0
