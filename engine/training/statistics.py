"""Is a difference between two networks more than noise? Paired over the same buildings, with bootstrap intervals.

``compare`` pairs two evaluation reports (``engine.training.evaluate``) row by
row; ``mean_report`` and ``mean_rows`` average several seeds' reports per
building first, so that an interval also takes out part of training's own
noise; ``differences`` pairs two networks' rows of one report per roof type
(a generated test set's). Every interval is the 2.5th to 97.5th percentile of
10,000 bootstrap means of the buildings' differences (seed 0): one that holds
0 is a difference within noise.
"""
from __future__ import annotations

import numpy as np

from ..errors import EngineError

METRICS = ("f_0.001", "cd", "f_0.02")
GENERATED_METRICS = ("mask_iou", "height_mae_m", *METRICS)
LOWER_IS_BETTER = ("cd", "height_mae_m")


def paired(values_a: np.ndarray, values_b: np.ndarray, resamples: int = 10000, seed: int = 0) -> dict:
    """A's and B's means, B minus A, and its 95 % bootstrap interval (buildings resampled)."""
    difference = values_b - values_a
    rng = np.random.default_rng(seed)
    means = difference[rng.integers(0, len(difference), (resamples, len(difference)))].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return {"a": float(values_a.mean()), "b": float(values_b.mean()), "b_minus_a": float(difference.mean()),
            "interval_95": [float(low), float(high)]}


def compare(report_a: dict, report_b: dict, row: str, row_b: str | None = None) -> dict:
    """Report B's row minus report A's (``row_b``: another row of B), per metric, over the buildings both
    scored; the automatic mask's IoU too where both reports have it."""
    row_b = row if row_b is None else row_b
    rows_b = {r["name"]: r for r in report_b["per_building"]}
    both = [(r, rows_b[r["name"]]) for r in report_a["per_building"] if r["name"] in rows_b]
    if not both:
        raise EngineError("the two reports share no building: score both on the same split")
    out = {"buildings": len(both)}
    for metric in METRICS:
        out[metric] = paired(np.array([a[row][metric] for a, _ in both]), np.array([b[row_b][metric] for _, b in both]))
    if all("mask_iou" in a and "mask_iou" in b for a, b in both):
        out["mask_iou"] = paired(np.array([a["mask_iou"] for a, _ in both]), np.array([b["mask_iou"] for _, b in both]))
    return out


def comparison_lines(result: dict) -> list[str]:
    """One line per metric of ``compare``'s result: A, B, B - A and its interval (CD in 10^-3)."""
    lines = []
    for metric, value in result.items():
        if metric != "buildings":
            scale = 1e3 if metric == "cd" else 1.0
            low, high = (v * scale for v in value["interval_95"])
            lines.append(f"  {metric:8s} A {value['a'] * scale:.4f}  B {value['b'] * scale:.4f}  "
                         f"B - A {value['b_minus_a'] * scale:+.4f}  [{low:+.4f}, {high:+.4f}]"
                         + ("  (x 10^-3)" if scale > 1 else ""))
    return lines


def worse_beyond_noise(result: dict) -> list[str]:
    """The metrics of ``compare``'s result on which B is worse than A beyond noise (the whole interval on the
    worse side of 0: below for F-scores and IoU, above for distances)."""
    worse = []
    for metric, value in result.items():
        if metric == "buildings":
            continue
        low, high = value["interval_95"]
        if (low > 0) if metric in LOWER_IS_BETTER else (high < 0):
            worse.append(metric)
    return worse


def mean_rows(rows: list[dict]) -> dict:
    """The per-metric mean of one building's rows, one per seed."""
    return {metric: float(np.mean([row[metric] for row in rows])) for metric in rows[0]}


def mean_report(reports: list[dict], row: str = "start") -> dict:
    """Several seeds' reports as one: each building's ``row`` figures (and mask IoU) averaged over them, in
    name order, for the buildings they all scored."""
    by_name = [{r["name"]: r for r in report["per_building"]} for report in reports]
    rows = []
    for name in sorted(set.intersection(*map(set, by_name))):
        own = [report[name] for report in by_name]
        rows.append({"name": name, row: mean_rows([r[row] for r in own])})
        if all("mask_iou" in r for r in own):
            rows[-1]["mask_iou"] = float(np.mean([r["mask_iou"] for r in own]))
    return {"per_building": rows}


def mean_generated(per_seed: list[dict]) -> list[dict]:
    """One row per generated building from several seeds' ``{name: (roof, a_row, b_row)}``: its roof type and
    A's and B's figures averaged over the seeds (for ``differences(rows, "a", "b")``)."""
    if any(set(buildings) != set(per_seed[0]) for buildings in per_seed):
        raise EngineError("the generated-set reports score different buildings: score every run on the same "
                          "generated test set (GENERATED_TEST=)")
    return [{"name": name, "roof": per_seed[0][name][0]}
            | {side: mean_rows([buildings[name][k] for buildings in per_seed]) for k, side in ((1, "a"), (2, "b"))}
            for name in sorted(per_seed[0])]


def differences(rows: list[dict], a: str, b: str) -> dict:
    """Per roof type and over all: b minus a, paired over the buildings, with a 95 % bootstrap interval."""
    out = {}
    for roof in sorted({row["roof"] for row in rows}) + ["all"]:
        members = [row for row in rows if roof in ("all", row["roof"])]
        out[roof] = {metric: paired(np.array([m[a][metric] for m in members]), np.array([m[b][metric] for m in members]))
                     for metric in GENERATED_METRICS}
    return out


def difference_table(result: dict, a: str, b: str) -> str:
    """``differences``'s result as a markdown table (CD in 10^-3)."""
    lines = [f"| roof | {b} - {a}: mask IoU | height error m | F@0.001 | CD x 10^-3 | F@0.02 |",
             "| --- | --- | --- | --- | --- | --- |"]
    for roof, metrics in result.items():
        cells = []
        for metric, value in metrics.items():
            scale = 1e3 if metric == "cd" else 1.0
            low, high = (v * scale for v in value["interval_95"])
            cells.append(f"{value['b_minus_a'] * scale:+.3f} [{low:+.3f}, {high:+.3f}]")
        lines.append(f"| {roof} | " + " | ".join(cells) + " |")
    return "\n".join(lines)
