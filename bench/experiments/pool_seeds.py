"""A mix against "roofgraph only", pooled over training seeds (README, "Does the generated data teach?").

    python bench/pool_seeds.py --pair runs/roofnet_ft_roofgraph runs/roofnet_mix_NAME \
        --pair runs/roofnet_ft_roofgraph_seed1 runs/roofnet_mix_NAME_seed1

Each --pair is a RoofGraph-only fine-tune and a mix of the same seed, both
scored by bench/roofnet_synthetic_mix.sh (RUN/roof_tables/metrics_*.json on
the validation split, the mix's RUN/synthetic_roofs.json on the generated
test set, which holds its twin's scores too). Per building, each network's
figures are averaged over the seeds, and the mix's mean is then compared with
the twins' mean, paired over the buildings, with a 95 % bootstrap interval
(bench/compare_reports.py). One seed's interval counts the buildings' spread
only; averaging over seeds also takes out part of training's own noise.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from compare_reports import compare, print_comparison  # noqa: E402
from synthetic_roofs import difference_table, differences  # noqa: E402

def read_json(path: Path) -> dict:
    if not path.is_file():
        raise SystemExit(f"error: {path} is missing: score the run first (bench/roofnet_synthetic_mix.sh)")
    return json.loads(path.read_text())


def mean_rows(rows: list[dict]) -> dict:
    """The per-metric mean of one building's rows, one per seed."""
    return {metric: float(np.mean([row[metric] for row in rows])) for metric in rows[0]}


def mean_report(runs: list[Path], masks: str) -> dict:
    """The runs' validation reports as one: each building's "start" figures (and mask IoU) averaged over them,
    in name order, for the buildings they all scored."""
    reports = [{row["name"]: row for row in read_json(run / "roof_tables" / f"metrics_{masks}.json")["per_building"]}
               for run in runs]
    rows = []
    for name in sorted(set.intersection(*map(set, reports))):
        own = [report[name] for report in reports]
        rows.append({"name": name, "start": mean_rows([row["start"] for row in own])})
        if all("mask_iou" in row for row in own):
            rows[-1]["mask_iou"] = float(np.mean([row["mask_iou"] for row in own]))
    return {"per_building": rows}


def pooled_val(pairs: list[tuple[Path, Path]], masks: str) -> dict:
    """compare_reports.compare on the twins' and the mixes' mean reports."""
    return compare(mean_report([twin for twin, _ in pairs], masks), mean_report([mix for _, mix in pairs], masks),
                   "start")


def network_labels(report: dict, pair: tuple[Path, Path], path: Path) -> list[str]:
    """The twin's and the mix's labels in a generated-set report, checked against the pair where it records
    its checkpoints (bench/synthetic_roofs.py; older reports do not)."""
    labels = [key for key in report["per_building"][0] if key not in ("name", "roof", "hip", "oracle_field")]
    if len(labels) != 2:
        raise SystemExit(f"error: {path} scores {len(labels)} roof networks ({', '.join(labels)}), not a twin and a "
                         "mix: score the pair alone (bench/roofnet_synthetic_mix.sh)")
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
    if any(set(buildings) != set(per_seed[0]) for buildings in per_seed):
        raise SystemExit("error: the synthetic_roofs.json reports score different buildings: score every run on the "
                         "same generated test set (GENERATED_TEST=)")
    return [{"name": name, "roof": per_seed[0][name][0]}
            | {side: mean_rows([buildings[name][k] for buildings in per_seed]) for k, side in ((1, "a"), (2, "b"))}
            for name in sorted(per_seed[0])]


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
        print_comparison(result)
    rows = pooled_generated(pairs)
    print(f"generated test set, {len(rows)} buildings, the rendered mask given (mask IoU: the automatic mask):")
    print(difference_table(differences(rows, "a", "b"), "a", "b"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
