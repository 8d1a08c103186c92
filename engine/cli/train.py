"""``python -m engine train``: train a model on a prepared dataset."""
from __future__ import annotations

import argparse
import os
from pathlib import Path

from ..nets.config import CONFIGS, OBJECTIVES

HELP = "train a model on a prepared dataset"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, help="a prepared dataset (python -m engine prepare)")
    parser.add_argument("--config", default="aim2pc", choices=sorted(CONFIGS))
    parser.add_argument("--out", required=True, help="the run folder (checkpoints, metrics log)")
    parser.add_argument("--steps", type=int, default=20000)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--lr", type=float, default=2e-3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    parser.add_argument("--checkpoint-minutes", type=float, default=5.0)
    parser.add_argument("--resume", action="store_true", help="continue the run in --out where it stopped")
    parser.add_argument("--no-augment", action="store_true")
    parser.add_argument("--encoder-weights", help="start the image encoder from a local state dict file")
    parser.add_argument("--init", help="start all weights from a checkpoint of the same network (fine-tuning)")
    parser.add_argument("--objective", choices=OBJECTIVES, help="override the configuration's (chamfer trains "
                                                                  "the one deterministic step from the start)")
    parser.add_argument("--validate-minutes", type=float, default=10.0,
                        help="how often to score the EMA model on a fixed handful of validation buildings")
    parser.add_argument("--validate-buildings", type=int, default=8, help="0 turns the learning curve off")
    parser.add_argument("--extra-data", action="append", default=[], metavar="DIR",
                        help="a prepared generated set whose every building joins the training split (repeatable)")
    parser.add_argument("--roofnet", help="start from the extrusion of this roof network's field (default: the "
                                          "hip rule of the mask)")


def objective_overrides(objective: str | None) -> dict | None:
    """Configuration changes for an --objective: chamfer trains, and so samples, one step from the clean start."""
    if objective == "chamfer":
        return {"objective": objective, "start_t": 1, "start_noise": 0.0, "sampler_steps": 1}
    return {"objective": objective} if objective else None


def run(args) -> int:
    from ..training.refinement import MODEL_FILE, STATE_FILE, report_training_end, run_training

    run_training(args.data, args.config, args.out, steps=args.steps, batch_size=args.batch, lr=args.lr,
                 seed=args.seed, device=args.device, resume=args.resume,
                 checkpoint_minutes=args.checkpoint_minutes, augment=not args.no_augment,
                 validate_minutes=args.validate_minutes, validate_buildings=args.validate_buildings,
                 encoder_weights=args.encoder_weights, init=args.init, roofnet_path=args.roofnet,
                 overrides=objective_overrides(args.objective), extra_data=args.extra_data)
    if int(os.environ.get("RANK", "0")) != 0:  # under torchrun only the first process saves, so it reports
        return 0
    return report_training_end(Path(args.out) / STATE_FILE, Path(args.out) / MODEL_FILE, "model")
