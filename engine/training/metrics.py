"""Chamfer distance and F-scores exactly as CONVENTIONS.md defines them.

Nearest neighbours come from a KD-tree (scipy), so 10,000 x 10,000 points
take a fraction of a second and no N x N matrix is ever built.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

FSCORE_SQUARED_THRESHOLD = 0.001  # on squared distances, the reading under which AIM2PC's table is consistent
FSCORE_PLAIN_THRESHOLD = 0.02  # on plain distances, the usual single-view convention


def nearest_distances(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Plain distance from every source point to its nearest target point."""
    distances, _ = cKDTree(np.asarray(target, dtype=np.float64)).query(np.asarray(source, dtype=np.float64), k=1)
    return distances


def _fscore(precision: float, recall: float) -> float:
    return 0.0 if precision + recall == 0 else 2 * precision * recall / (precision + recall)


def cloud_metrics(predicted: np.ndarray, truth: np.ndarray) -> dict:
    """``cd`` (unscaled), ``f_0.001`` (squared distances) and ``f_0.02`` (plain distances)."""
    to_truth = nearest_distances(predicted, truth)
    to_prediction = nearest_distances(truth, predicted)
    cd = float(np.mean(to_truth ** 2) + np.mean(to_prediction ** 2))
    f_squared = _fscore(float(np.mean(to_truth ** 2 < FSCORE_SQUARED_THRESHOLD)),
                        float(np.mean(to_prediction ** 2 < FSCORE_SQUARED_THRESHOLD)))
    f_plain = _fscore(float(np.mean(to_truth < FSCORE_PLAIN_THRESHOLD)),
                      float(np.mean(to_prediction < FSCORE_PLAIN_THRESHOLD)))
    return {"cd": cd, "f_0.001": f_squared, "f_0.02": f_plain}


def mean_metrics(rows: list[dict]) -> dict:
    keys = ("cd", "f_0.001", "f_0.02")
    return {key: float(np.mean([row[key] for row in rows])) if rows else float("nan") for key in keys}
