"""Is a difference between two evaluation reports more than noise? Paired over the same buildings.

    python bench/compare_reports.py A/metrics_label.json B/metrics_label.json [--row start]
    python bench/compare_reports.py R/metrics_label.json R/metrics_label.json --row start --row-b model

For each metric of the row (F@0.001, CD, F@0.02, and the automatic mask's IoU
where the reports have it): the mean of B minus A over the buildings both
scored, and a 95 % bootstrap interval of that mean (10,000 resamples of the
buildings, seed 0). An interval that holds 0 is a difference within noise.
With --row-b, B's row is another one (one report's refinement against its start).
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np


def paired(values_a: np.ndarray, values_b: np.ndarray, resamples: int = 10000, seed: int = 0) -> dict:
    difference = values_b - values_a
    rng = np.random.default_rng(seed)
    means = difference[rng.integers(0, len(difference), (resamples, len(difference)))].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return {"a": float(values_a.mean()), "b": float(values_b.mean()), "b_minus_a": float(difference.mean()),
            "interval_95": [float(low), float(high)]}


def compare(report_a: dict, report_b: dict, row: str, row_b: str | None = None) -> dict:
    row_b = row if row_b is None else row_b
    rows_b = {r["name"]: r for r in report_b["per_building"]}
    both = [(r, rows_b[r["name"]]) for r in report_a["per_building"] if r["name"] in rows_b]
    out = {"buildings": len(both)}
    for metric in ("f_0.001", "cd", "f_0.02"):
        out[metric] = paired(np.array([a[row][metric] for a, _ in both]), np.array([b[row_b][metric] for _, b in both]))
    if all("mask_iou" in a and "mask_iou" in b for a, b in both):
        out["mask_iou"] = paired(np.array([a["mask_iou"] for a, _ in both]), np.array([b["mask_iou"] for _, b in both]))
    return out


def print_comparison(result: dict) -> None:
    """One line per metric of compare()'s result: A, B, B - A and its interval (CD in 10^-3)."""
    for metric, value in result.items():
        if metric != "buildings":
            scale = 1e3 if metric == "cd" else 1.0
            low, high = (v * scale for v in value["interval_95"])
            print(f"  {metric:8s} A {value['a'] * scale:.4f}  B {value['b'] * scale:.4f}  "
                  f"B - A {value['b_minus_a'] * scale:+.4f}  [{low:+.4f}, {high:+.4f}]" + ("  (x 10^-3)" if scale > 1 else ""))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for report in ("a", "b"):
        parser.add_argument(report, help=f"evaluation report {report.upper()} (metrics JSON)")
    parser.add_argument("--row", default="start", help="the report's row (start, model, hip, ...)")
    parser.add_argument("--row-b", help="B's row, if not --row")
    args = parser.parse_args(argv)
    with open(args.a) as a, open(args.b) as b:
        result = compare(json.load(a), json.load(b), args.row, args.row_b)
    rows = args.row if args.row_b in (None, args.row) else f"{args.row} (A) and {args.row_b} (B)"
    print(f"{result['buildings']} buildings, row {rows}: B - A (95 % bootstrap interval)")
    print_comparison(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
