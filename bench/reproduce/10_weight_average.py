"""Step 10 of the chain: a roof network whose weights are the average of the shipped one and a fine-tune of it.

    python -m bench.reproduce.10_weight_average --fine-tuned runs/roofnet_real_gentle/roofnet.pt --share 0.5 \
        --out runs/roofnet_real_gentle_average/roofnet.pt [--base engine/models/aim2pc/roofnet_default.pt]

Each weight is (1 - share) times the base network's plus ``share`` times the fine-tune's (WiSE-FT: Wortsman
et al., "Robust fine-tuning of zero-shot models", 2022). A fine-tune of a network stays in the same basin, so
the line between the two holds networks that keep most of the base's accuracy on its own data and most of
the fine-tune's on the new: here the dataset's photos and the real tiles (docs/results.md, "A fine-tune with
real tiles"). The roof network normalises by groups, not by batch statistics, so no statistics need
recomputing. The fine-tune's configuration (and presence threshold) is kept; the checkpoint's ``extra``
names both parents and the share. No training: a second on the CPU. Step 8 judges the result.
"""
from __future__ import annotations

import argparse
import os
import sys

import torch

from engine.errors import EngineError
from engine.nets.checkpoints import DEFAULT_ROOFNET, load_roofnet, save_roofnet


def averaged(base, fine_tuned, share: float):
    """``fine_tuned`` with each floating-point weight moved to (1 - share) * base + share * fine_tuned."""
    if not 0.0 <= share <= 1.0:
        raise EngineError(f"--share must lie in 0..1 (the fine-tune's part of each weight), not {share}")
    base_weights, weights = base.state_dict(), fine_tuned.state_dict()
    if base_weights.keys() != weights.keys() or any(base_weights[k].shape != weights[k].shape for k in weights):
        raise EngineError("the two roof networks differ in shape: a weight average needs a fine-tune of the base")
    fine_tuned.load_state_dict({key: torch.lerp(base_weights[key], value, share) if value.is_floating_point()
                                else value for key, value in weights.items()})
    return fine_tuned


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__.split("\n\n", 1)[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--fine-tuned", required=True, help="a fine-tune of the base (a run's roofnet.pt)")
    parser.add_argument("--share", type=float, default=0.5, help="the fine-tune's part of each weight (0..1)")
    parser.add_argument("--base", default=str(DEFAULT_ROOFNET), help="the network it was fine-tuned from")
    parser.add_argument("--out", required=True, help="where to write the averaged roofnet.pt")
    args = parser.parse_args(argv)
    try:
        network = averaged(load_roofnet(args.base), load_roofnet(args.fine_tuned), args.share)
    except EngineError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    save_roofnet(args.out, network, {"weight_average": {"base": os.path.relpath(args.base),
                                                        "fine_tuned": args.fine_tuned, "share": args.share}})
    print(f"roof network written to {args.out} ({args.share:g} of {args.fine_tuned}, "
          f"{1 - args.share:g} of {args.base})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
