"""Summaries of a campaign: best-seen curves and their median and 90 % band."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

BAND = (5.0, 95.0)  # percentiles of the paper's 90 % band


def best_seen(values: Sequence[float], maximize: bool) -> list[float]:
    """Running best of a sequence of objective values."""
    acc = np.maximum.accumulate if maximize else np.minimum.accumulate
    return acc(np.asarray(values, dtype=float)).tolist()


def band(curves: Sequence[Sequence[float]]) -> dict[str, list[float]]:
    """Median and 5th/95th percentile per step over runs (rows)."""
    a = np.asarray(curves, dtype=float)
    lo, hi = np.percentile(a, BAND, axis=0)
    return {"median": np.median(a, axis=0).tolist(), "low": lo.tolist(), "high": hi.tolist()}
