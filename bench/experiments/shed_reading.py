"""How do roof networks read the shed roofs of a generated test set? (docs/experiments/generated-data-study.md)

    python -m bench.experiments.shed_reading [--data data/synthetic_test_prepared] [--source data/synthetic_test] \
        [--roofnet CKPT --label NAME ...]

For each network, with the rendered mask given: the mean relative roof height
it reads over each shed roof (the truth's is about 0.5: a plane from 0 to 1),
and how many shed roofs it reads as flat (a mean below 0.1), over all and at fine and coarse GSDs (the
generator's tile courses are several pixels wide below 0.15 m/px and blur into the roof above it), and
how many pixels one course spans at each network's working resolution for the fine sheds (below 2, the
Nyquist limit, the network's input cannot show it).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np


from engine.data.dataset import PreparedDataset
from engine.roof.reading import read_roofs
from engine.roof.truth import relative_roof
from engine.nets.checkpoints import load_roofnet

FLAT_MEAN = 0.1
FINE_GSD_M = 0.15


def course_line(period: np.ndarray, resolution: int) -> str:
    return (f"  a tile course of the fine sheds at its {resolution} pixels: median {np.median(period):.2f} px "
            f"(min {period.min():.2f}, max {period.max():.2f}), under 2 px on {int((period < 2).sum())} of {period.size}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default="data/synthetic_test_prepared")
    parser.add_argument("--source", default="data/synthetic_test", help="the generated folder (meta/)")
    parser.add_argument("--roofnet", action="append", help="default: the bundled one and the RoofGraph-only fine-tune")
    parser.add_argument("--label", action="append")
    args = parser.parse_args(argv)
    paths = args.roofnet or [None, "runs/roofnet_ft_roofgraph/roofnet.pt"]
    labels = args.label or ["shipped" if path is None else Path(path).parent.name for path in paths]
    nets = {label: load_roofnet(path) for label, path in zip(labels, paths)}
    dataset = PreparedDataset(args.data, split=None)
    truth, fine, course_share, read = [], [], [], {label: [] for label in nets}
    for i, name in enumerate(dataset.names):
        meta = json.loads((Path(args.source) / "meta" / f"{name}.json").read_text())
        if meta["roof"] != "shed":
            continue
        fine.append(meta["gsd_m"] < FINE_GSD_M)
        # one course across the slope as a share of the crop's longer side, which the letterbox and the
        # network's input both fit to their width (version-1 sets have no courses: 0)
        course_share.append(meta.get("course_m", 0.0) * math.cos(math.radians(meta["pitch_deg"])) / meta["gsd_m"]
                            / max(meta["crop"]["width"], meta["crop"]["height"]))
        item = dataset[i]
        mask = item["mask"].astype(bool)
        truth.append(relative_roof(item)[mask].mean())
        for label, net in nets.items():
            read[label].append(read_roofs(net, [item["image"]], [mask], strict=False)[0].relative[mask].mean())
    print(f"{len(truth)} shed roofs, mean true relative height {np.mean(truth):.3f}")
    fine = np.array(fine)
    by_gsd = {f"below {FINE_GSD_M} m/px": fine, "at or above": ~fine}
    fine_course_share = np.array(course_share)[fine]
    for label, means in read.items():
        flat = np.array(means) < FLAT_MEAN
        split = ", ".join(f"{int(flat[part].sum())} of {int(part.sum())} {where}" for where, part in by_gsd.items())
        print(f"{label}: mean read {np.mean(means):.3f}, read as flat (mean < {FLAT_MEAN}) {int(flat.sum())} of "
              f"{len(means)}: {split}")
        period = fine_course_share * nets[label].config.resolution
        if period.size and period.max() > 0:
            print(course_line(period, nets[label].config.resolution))
    return 0


if __name__ == "__main__":
    sys.exit(main())
