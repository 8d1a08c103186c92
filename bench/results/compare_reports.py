"""Is a difference between two evaluation reports more than noise? Paired over the same buildings.

    python -m bench.results.compare_reports A/metrics_label.json B/metrics_label.json [--row start]
    python -m bench.results.compare_reports R/metrics_label.json R/metrics_label.json --row start --row-b model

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

from engine.training.statistics import compare, comparison_lines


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
    print("\n".join(comparison_lines(result)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
