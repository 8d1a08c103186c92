"""A mix against "roofgraph only", pooled over training seeds (docs/experiments/generated-data-study.md).

    python -m bench.experiments.pool_seeds --pair runs/roofnet_ft_roofgraph runs/roofnet_mix_NAME \
        --pair runs/roofnet_ft_roofgraph_seed1 runs/roofnet_mix_NAME_seed1

Each --pair is a RoofGraph-only fine-tune and a mix of the same seed, both
scored by bench/experiments/roofnet_synthetic_mix.sh (RUN/roof_tables/metrics_*.json on
the validation split, the mix's RUN/synthetic_roofs.json on the generated
test set, which holds its twin's scores too). Per building, each network's
figures are averaged over the seeds, and the mix's mean is then compared with
the twins' mean, paired over the buildings, with a 95 % bootstrap interval
(engine.training.statistics). One seed's interval counts the buildings' spread
only; averaging over seeds also takes out part of training's own noise.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from engine.errors import EngineError
from engine.training.statistics import (compare, comparison_lines, difference_table, differences, mean_generated,
                                        mean_report)


def read_json(path: Path) -> dict:
    if not path.is_file():
        raise SystemExit(f"error: {path} is missing: score the run first (bench/experiments/roofnet_synthetic_mix.sh)")
    return json.loads(path.read_text())


def pooled_val(pairs: list[tuple[Path, Path]], masks: str) -> dict:
    """The twins' and the mixes' validation reports, each side averaged per building over the seeds, paired."""
    def side(runs):
        return mean_report([read_json(run / "roof_tables" / f"metrics_{masks}.json") for run in runs])

    return compare(side([twin for twin, _ in pairs]), side([mix for _, mix in pairs]), "start")


def network_labels(report: dict, pair: tuple[Path, Path], path: Path) -> list[str]:
    """The twin's and the mix's labels in a generated-set report, checked against the pair where it records
    its checkpoints (bench/results/synthetic_roofs.py; older reports do not)."""
    labels = [key for key in report["per_building"][0] if key not in ("name", "roof", "hip", "oracle_field")]
    if len(labels) != 2:
        raise SystemExit(f"error: {path} scores {len(labels)} roof networks ({', '.join(labels)}), not a twin and a "
                         "mix: score the pair alone (bench/experiments/roofnet_synthetic_mix.sh)")
    recorded = report.get("roofnets")
    if recorded is not None:
        for label, run in zip(labels, pair):
            if recorded[label] != str((run / "roofnet.pt").resolve()):
                raise SystemExit(f"error: {path} scores {recorded[label]} as {label}, not {run / 'roofnet.pt'}: "
                                 "pair each mix with the RoofGraph-only run it was scored against (BASE=)")
    return labels


def pooled_generated(pairs: list[tuple[Path, Path]]) -> list[dict]:
    """One row per generated building: its roof type, and the twins' ("a") and mixes' ("b") mean figures."""
    per_seed = []
    for pair in pairs:
        path = pair[1] / "synthetic_roofs.json"
        report = read_json(path)
        labels = network_labels(report, pair, path)
        per_seed.append({row["name"]: (row["roof"], row[labels[0]], row[labels[1]]) for row in report["per_building"]})
    try:
        return mean_generated(per_seed)
    except EngineError as error:
        raise SystemExit(f"error: {error}") from None


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pair", nargs=2, action="append", required=True, metavar=("ROOFGRAPH_ONLY", "MIX"),
                        type=Path, help="a RoofGraph-only run and a mix run of the same seed (repeatable)")
    args = parser.parse_args(argv)
    pairs = [tuple(pair) for pair in args.pair]
    print(f"{len(pairs)} seeds, each building's figures averaged over them: the mixes (B) against their "
          "RoofGraph-only twins (A)")
    for masks in ("label", "network"):
        result = pooled_val(pairs, masks)
        print(f"RoofGraphDataset val, {masks} masks, the field alone, {result.pop('buildings')} buildings:")
        print("\n".join(comparison_lines(result)))
    rows = pooled_generated(pairs)
    print(f"generated test set, {len(rows)} buildings, the rendered mask given (mask IoU: the automatic mask):")
    print(difference_table(differences(rows, "a", "b"), "a", "b"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
