"""Step 8 of the chain: a candidate against the shipped model, paired on the validation split, before it ships.

    python -m bench.reproduce.08_promote --candidate runs/roofnet_mix_gcap1_rise_share16_until50_750/roofnet.pt \
        --kind roofnet [--data data/roofgraph] [--limit N] [--write]
    python -m bench.reproduce.08_promote --candidate runs/refine_chamfer_on_shipped_roofnet/model.pt --kind refinement

Both are scored by ``engine.training.evaluate`` on the validation split (10,000 points, seed 0), with the label
masks and with the roof network's automatic masks; the other model is the shipped one in both. Compared rows:
for a roof network the field alone (``start``) and the default's step on it (``model``), for a refinement its
step (``model``). Each figure (F@0.001, CD, F@0.02, and the automatic masks' IoU) is paired over the
buildings: the candidate minus the shipped one, with a 95 % bootstrap interval (``engine.training.statistics``).

The rule: the candidate may replace the shipped model only when it is no worse beyond noise, that is when no
compared figure, with either kind of mask, has its whole interval on the worse side of 0. Without --write
this only says so (exit status 0: it would be promoted, 1: refused); with --write an accepted candidate is
copied over the shipped pipeline's file in engine/models/aim2pc/ (atomically) and its sha256 recorded in the
folder's model_index.json, a refused one never. The validation split is where settings are
chosen; say in the commit what the candidate gives up elsewhere (docs/models.md).
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

from engine.core.files import atomic_path
from engine.nets.checkpoints import DEFAULT_CHECKPOINT, DEFAULT_ROOFNET, record_file
from engine.settings import MASK_SOURCES
from engine.training.evaluate import evaluate
from engine.training.statistics import compare, comparison_lines, worse_beyond_noise

KINDS = {"roofnet": (DEFAULT_ROOFNET, ("start", "model")), "refinement": (DEFAULT_CHECKPOINT, ("model",))}


def scored(kind: str, candidate: str | None, data: str, limit: int | None, masks: str) -> dict:
    """The validation report of the shipped models with ``candidate`` (None: the shipped one) in ``kind``'s place."""
    models = {"roof_checkpoint": candidate} if kind == "roofnet" else {"checkpoint": candidate}
    return evaluate(data, split="val", limit=limit, masks=masks, progress=False, **models)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__.split("\n\n", 2)[2],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--candidate", required=True, help="the checkpoint to promote (a run's roofnet.pt or model.pt)")
    parser.add_argument("--kind", required=True, choices=sorted(KINDS), help="which shipped model it would replace")
    parser.add_argument("--data", default="data/roofgraph", help="the prepared RoofGraphDataset")
    parser.add_argument("--limit", type=int, help="the first N validation buildings only (a smoke run)")
    parser.add_argument("--write", action="store_true", help="copy an accepted candidate into engine/models/aim2pc/")
    args = parser.parse_args(argv)
    shipped, rows = KINDS[args.kind]
    worse = []
    for masks in MASK_SOURCES:
        report_shipped = scored(args.kind, None, args.data, args.limit, masks)
        report_candidate = scored(args.kind, args.candidate, args.data, args.limit, masks)
        for row in rows:
            result = compare(report_shipped, report_candidate, row)
            print(f"{masks} masks, row {row}, {result['buildings']} validation buildings: candidate (B) minus "
                  f"shipped (A), 95 % bootstrap interval")
            print("\n".join(comparison_lines(result)))
            worse += [f"{metric} ({masks} masks, {row})" for metric in worse_beyond_noise(result)]
    if worse:
        print(f"refused: {args.candidate} is worse than {shipped} beyond noise on {', '.join(worse)}")
        return 1
    if not args.write:
        print(f"accepted: no worse beyond noise than {shipped} (pass --write to copy it there)")
        return 0
    with atomic_path(shipped) as temporary:
        shutil.copyfile(args.candidate, temporary)
    record_file(shipped)  # the pipeline's index takes its sha256, or the engine refuses the changed file
    print(f"accepted and written: {Path(args.candidate)} -> {shipped}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
