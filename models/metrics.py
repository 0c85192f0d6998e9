"""The seed paper's two measures of a prior's quality, Pearson r and the MAE, and the "± spread" of
its tables. One implementation for the engine, the training and the benchmarks.

r is undefined (None) with fewer than 3 distinct predictions or a constant truth: two points always
lie on a line, so r = ±1 there says nothing about the prior. A run stuck between two settings has two
distinct predictions however many times it measures them (measurement noise makes the measured
values differ, not the settings).
"""

from __future__ import annotations

import statistics
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

ArrayLike = npt.ArrayLike  # sequences, numpy arrays, CPU torch tensors


def _pair(prediction: ArrayLike, truth: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(prediction, dtype=np.float64).reshape(-1)
    t = np.asarray(truth, dtype=np.float64).reshape(-1)
    if p.shape != t.shape:
        raise ValueError(f"{p.size} predictions for {t.size} observations")
    return p, t


def pearson(prediction: ArrayLike, truth: ArrayLike) -> float | None:
    """Pearson's r of two equally long sequences; None where it is undefined (see the module doc)."""
    p, t = _pair(prediction, truth)
    if len(set(p.tolist())) < 3 or np.all(t == t[0]):
        return None
    dp, dt = p - p.mean(), t - t.mean()
    r = float(np.dot(dp, dt) / np.sqrt(np.dot(dp, dp) * np.dot(dt, dt)))
    return min(1.0, max(-1.0, r))  # rounding may step just outside [-1, 1]


def mae(prediction: ArrayLike, truth: ArrayLike) -> float | None:
    """Mean absolute error, in the units of the values; None without data."""
    p, t = _pair(prediction, truth)
    return float(np.mean(np.abs(t - p))) if p.size else None


def agreement(prediction: ArrayLike, truth: ArrayLike) -> dict[str, float | None]:
    """{"r": Pearson's r, "mae": the MAE}: a prediction against the truth, as the paper's tables give it."""
    return {"r": pearson(prediction, truth), "mae": mae(prediction, truth)}


def spread(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for a single value), as the paper's "± spread"."""
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0
