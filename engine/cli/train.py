"""``python -m engine train``: train a refinement on a prepared dataset (engine.training.refinement).

Settings left out keep their defaults for a new run and the run's own for ``--resume`` (which refuses the
ones given that differ); nothing heavy is imported before ``run``.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..nets.config import CONFIGS, OBJECTIVES
from .common import ProgressBar
from ..training.settings import RefinementTraining, objective_overrides

HELP = "train a model on a prepared dataset"


def defaults(kind: type):
    """The help text's "default X" of each setting of a settings dataclass."""
    return lambda name: f"default {kind.__dataclass_fields__[name].default}"


default = defaults(RefinementTraining)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="a prepared dataset (python -m engine prepare)")
    parser.add_argument("--config", choices=sorted(CONFIGS), help="the network (default aim2pc)")
    parser.add_argument("--out", required=True, help="the run folder (checkpoints, metrics log)")
    parser.add_argument("--steps", type=int, help=default("steps"))
    parser.add_argument("--batch", type=int, help=default("batch_size"))
    parser.add_argument("--lr", type=float, help=f"the peak learning rate ({default('lr')})")
    parser.add_argument("--seed", type=int, help=default("seed"))
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--checkpoint-minutes", type=float, default=5.0)
    parser.add_argument("--resume", action="store_true", help="continue the run in --out where it stopped")
    parser.add_argument("--no-augment", dest="augment", action="store_false", default=None)
    parser.add_argument("--init", help="start all weights from a checkpoint of the same network (fine-tuning)")
    parser.add_argument("--objective", choices=OBJECTIVES, help="override the configuration's (chamfer trains "
                                                                  "the one deterministic step from the start)")
    parser.add_argument("--validate-minutes", type=float,
                        help=f"how often to score the EMA model on a fixed handful of validation buildings "
                             f"({default('validate_minutes')})")
    parser.add_argument("--validate-buildings", type=int,
                        help=f"0 turns the learning curve off ({default('validate_buildings')})")
    parser.add_argument("--extra-data", action="append", metavar="DIR",
                        help="a prepared generated set whose every building joins the training split (repeatable)")
    parser.add_argument("--roofnet", help="start from the extrusion of this roof network's field (default: the "
                                          "hip rule of the mask)")


def settings(args) -> dict:
    """The settings the command line names (those it leaves out are not in it)."""
    from ..nets.config import get_config

    named = {"data": args.data, "steps": args.steps, "batch_size": args.batch, "lr": args.lr, "seed": args.seed,
             "augment": args.augment, "init": args.init, "validate_minutes": args.validate_minutes,
             "validate_buildings": args.validate_buildings, "extra_data": args.extra_data, "roofnet": args.roofnet}
    if args.config or args.objective:
        named["model"] = get_config(args.config or "aim2pc", **objective_overrides(args.objective))
    return {name: value for name, value in named.items() if value is not None}


def run(args) -> int:
    from ..training.refinement import MODEL_FILE, train_refinement

    with TrainingProgress(desc="train") as progress:
        train_refinement(args.out, settings(args), resume=args.resume, device=args.device,
                         checkpoint_minutes=args.checkpoint_minutes, progress=progress)
    if int(os.environ.get("RANK", "0")) != 0:  # under torchrun only the first process saves, so it reports
        return 0
    return report_training_end(Path(args.out), MODEL_FILE, "model")


class TrainingProgress(ProgressBar):
    """A training loop's ``progress(step, steps, row)``: the bar starts at the step a resumed run is at, with the
    loss and the steps per second beside it."""

    def __call__(self, step: int, steps: int, row: dict) -> None:
        if self.bar is None:
            self.options["initial"] = step - 1
        super().__call__(step, steps)
        self.bar.set_postfix(loss=f"{row['loss']:.4f}", it_s=f"{self.bar.format_dict.get('rate') or 0:.2f}")


def report_training_end(out: Path, model_file: str, what: str) -> int:
    """A training command's last word and exit status: 0 and "WHAT written to ..." for a finished run; 130 and
    how to resume for one that Ctrl-C or SIGTERM stopped, saved but unfinished (scripts take the written line
    to mean finished, and skip the run)."""
    from ..training.loop import run_state

    step, steps = run_state(out)
    if step < steps:
        print(f"stopped at step {step} of {steps}: the run is saved in {out}; give the same command with --resume "
              "to continue it", file=sys.stderr)
        return 130
    print(f"{what} written to {out / model_file}")
    return 0
