"""How much of the dataset's own update survives in a mixed batch (docs/experiments/generated-data-study.md).

    python -m bench.experiments.gradient_share --roofnet runs/roofnet/roofnet.pt --data data/roofgraph \
        --extra-data data/height/synthetic_train_prepared [--batches 24] [--share 0.08]

train-roof clips each step's gradient to a norm of 1. If the generated rows'
gradient is much larger than the dataset rows', a batch that holds one or two
of them is clipped hard, and the dataset rows' part of the step shrinks with
it. For batches drawn as train-roof draws them (draw_batch: the same
generator, share, augmentation and masks given; L1 height loss, every other
option at its default), this prints the gradient norm of the whole batch's
mean loss, of its dataset rows' alone and of its generated rows' alone; the
dataset rows' update kept: the clipped whole step projected on the dataset
rows' direction, over the clipped step of the dataset rows alone and over
their share of the rows (about 1 if the generated rows took nothing from
it); and each source's gradient norm per loss term (mask, relative height,
downhill direction).
"""
from __future__ import annotations

import argparse

import numpy as np
import torch


from engine.training.roofnet import draw_batch, height_weights, load_training_set, roof_losses
from engine.training.settings import HEIGHT_WEIGHTS
from engine.nets.roofnet import network_inputs
from engine.nets.checkpoints import load_roofnet

CLIP_NORM = 1.0  # train-roof's clip_grad_norm_


def gradient(model, batch: dict, given: torch.Tensor, rows: torch.Tensor) -> tuple[torch.Tensor, dict]:
    """The flattened gradient of train-roof's loss on the chosen rows of a batch, and each loss term's norm."""
    part = {key: value[rows] for key, value in batch.items()}
    parameters = list(model.parameters())
    losses = roof_losses(model(network_inputs(part["image"], part["mask"], model.config.resolution, given[rows])), part)
    flat = {}
    for name, loss in losses.items():
        grads = torch.autograd.grad(loss, parameters, retain_graph=True, allow_unused=True)
        flat[name] = torch.cat([torch.zeros(p.numel()) if g is None else g.flatten() for p, g in zip(parameters, grads)])
    return sum(flat.values()), {name: float(vector.norm()) for name, vector in flat.items()}


def clipped(vector: torch.Tensor) -> torch.Tensor:
    return vector * min(1.0, CLIP_NORM / float(vector.norm()))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--roofnet", required=True, help="the roof network the fine-tunes start from")
    parser.add_argument("--data", required=True)
    parser.add_argument("--extra-data", action="append", required=True, metavar="DIR")
    parser.add_argument("--share", type=float, default=0.08, help="--extra-share of the mix (above 0, below 1)")
    # The diary's runs measured "capped-rise", a weighting since refuted and removed from the trainer.
    parser.add_argument("--height-weight", default="rise", choices=HEIGHT_WEIGHTS,
                        help="--extra-height-weight of the mix")
    parser.add_argument("--batches", type=int, default=24)
    parser.add_argument("--batch", type=int, default=16)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    if not 0.0 < args.share < 1.0:
        parser.error(f"--share {args.share}: a batch must be able to hold both sources; give a value above 0 and below 1")
    torch.manual_seed(0)
    model = load_roofnet(args.roofnet).train()
    train, base_count = load_training_set(args.data, args.extra_data)
    train["height_weight"] = height_weights(train.pop("rise"), base_count, args.height_weight)
    rows_seen, terms = [], {"dataset": [], "generated": []}
    for step in range(10 * args.batches):  # only the batches holding both sources are measured
        generator = torch.Generator().manual_seed(args.seed * 1_000_003 + step)
        batch, extra, given = draw_batch(train, generator, args.batch, base_count, args.share, 0.5)
        if not extra.any() or extra.all():
            continue
        whole, _ = gradient(model, batch, given, torch.ones_like(extra))
        base, terms_base = gradient(model, batch, given, ~extra)
        generated, terms_generated = gradient(model, batch, given, extra)
        terms["dataset"].append(terms_base)
        terms["generated"].append(terms_generated)
        share = float((~extra).float().mean())
        kept = float(clipped(whole) @ (base / base.norm())) / float(clipped(base).norm()) / share
        rows_seen.append((int(extra.sum()), float(whole.norm()), float(base.norm()), float(generated.norm()), kept))
        print(f"step {step}: {rows_seen[-1][0]} generated rows, norms whole {rows_seen[-1][1]:.3f}, dataset rows "
              f"{rows_seen[-1][2]:.3f}, generated rows {rows_seen[-1][3]:.3f}; dataset update kept {kept:.3f}",
              flush=True)
        if len(rows_seen) == args.batches:
            break
    if not rows_seen:
        raise SystemExit(f"error: no batch of {10 * args.batches} held both sources: raise --share or --batch")
    table = np.array(rows_seen)
    print(f"{len(table)} mixed batches: median norms whole {np.median(table[:, 1]):.3f}, dataset rows "
          f"{np.median(table[:, 2]):.3f}, generated rows {np.median(table[:, 3]):.3f}; clipped "
          f"{np.mean(table[:, 1] > CLIP_NORM):.0%} (dataset rows alone {np.mean(table[:, 2] > CLIP_NORM):.0%}); "
          f"dataset update kept: mean {table[:, 4].mean():.3f}, range {table[:, 4].min():.3f} to {table[:, 4].max():.3f}")
    for source, rows in terms.items():
        print(f"median gradient norm per loss term, {source} rows: " + ", ".join(
            f"{name} {np.median([row[name] for row in rows]):.3f}" for name in rows[0]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
