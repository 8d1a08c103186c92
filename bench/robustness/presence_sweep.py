"""What a presence threshold refuses, read from an imagery bench's JSON (no network needed).

    python -m bench.robustness.presence_sweep runs/imagery/imagery.json [--thresholds 0.01 0.05 0.1 0.2 0.3]

Per threshold, the share refused of: the clean validation split; the held-out sources' buildings on their tiles;
the real single-house crops (bench.results.real_crops), centred (GSD given) and off-centre; the crops of
``../shared/realworld`` among them (centred and off-centre: none may be refused); the generated and the real-tile
images with no building (all should be). An image where no building was found at the centre is refused at any
threshold.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from bench.results.real_crops import REALWORLD_SETS
from bench.robustness.imagery import NO_LOOK, REAL_NEGATIVES, refused


def presences(sets) -> list[float | None]:
    """The presences of ``sets``' readings (None: no building found at the centre)."""
    return [value for readings in sets for value in readings["presences"]]


def groups(readings: dict) -> dict[str, list[float | None]]:
    crops = {name: value for name, value in readings["real_crops"].items() if not name.endswith(NO_LOOK)}

    def real_crops(way: str, realworld_only: bool = False) -> list[float | None]:
        return presences(value for name, value in crops.items() if way in name
                         and (not realworld_only or name.startswith(REALWORLD_SETS)))

    empty = readings["no_building"]
    return {"validation split": presences([readings["validation"]["none"]]),
            "held-out tiles' buildings": presences(readings["realworld_held_out"].values()),
            "real house crops, centred": real_crops("centred, GSD given"),
            "real house crops, off-centre": real_crops("off-centre"),
            "../shared/realworld crops, both ways": (real_crops("centred, GSD given", True)
                                                     + real_crops("off-centre", True)),
            "generated, no building": presences(value for name, value in empty.items() if name != REAL_NEGATIVES),
            "real tiles, no building": presences([empty[REAL_NEGATIVES]])}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("imagery_json", help="OUT/imagery.json of python -m bench.robustness.imagery")
    parser.add_argument("--thresholds", type=float, nargs="+", default=[0.01, 0.05, 0.1, 0.2, 0.3, 0.5])
    args = parser.parse_args(argv)
    try:
        with open(args.imagery_json, encoding="utf-8") as file:
            sets = groups(json.load(file)["readings"])
        shares = [[np.mean([refused(p, threshold) for p in values]) for values in sets.values()]
                  for threshold in args.thresholds]
    except (OSError, ValueError, KeyError, TypeError) as error:
        print(f"{args.imagery_json}: not an imagery bench's JSON ({error}); run python -m bench.robustness.imagery",
              file=sys.stderr)
        return 2
    print("| refused at | " + " | ".join(f"{name} ({len(values)})" for name, values in sets.items()) + " |")
    print("| --- |" + " --- |" * len(sets))
    for threshold, row in zip(args.thresholds, shares):
        print(f"| {threshold:g} | " + " | ".join(f"{share:.1%}" for share in row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
