"""Summaries of a campaign: best-seen curves and their median and 90 % band."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from service.problem import SAME_SETTING  # here of the range alone: a campaign's points carry no tolerances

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


def compare(arm: npt.ArrayLike, constant: npt.ArrayLike, maximize: bool) -> dict[str, float | int | None]:
    """An arm against the constant prior at one step, run i against run i (common random numbers).

    Paired Wilcoxon signed-rank test and Mann–Whitney U test, two-sided; `better` counts the runs
    where the arm's best-seen beats its constant-prior twin. p is None where a test is undefined
    (every pair tied, or fewer than 2 runs).
    """
    from scipy import stats

    a, c = np.asarray(arm, dtype=float), np.asarray(constant, dtype=float)
    n = min(len(a), len(c))
    a, c = a[:n], c[:n]
    gain = (a - c) if maximize else (c - a)
    wilcoxon = None
    if n >= 2 and np.any(gain != 0):
        wilcoxon = float(stats.wilcoxon(a, c, zero_method="wilcox", alternative="two-sided").pvalue)
    mann_whitney = float(stats.mannwhitneyu(a, c, alternative="two-sided").pvalue) if n >= 2 else None
    return {"n": n, "better": int(np.sum(gain > 0)), "tied": int(np.sum(gain == 0)), "p_wilcoxon": wilcoxon,
            "p_mann_whitney": mann_whitney}


def significant_steps(
    arm: npt.ArrayLike, constant: npt.ArrayLike, maximize: bool, alpha: float = 0.05
) -> dict[str, list[int]]:
    """The steps (every one from 1, not only a table's) at which an arm's median best-seen is better
    ("ahead") or worse ("behind") than the constant prior's with a paired Wilcoxon p below `alpha`.
    `arm`, `constant`: best-seen curves, one row per run, run i against run i."""
    a, c = np.asarray(arm, dtype=float), np.asarray(constant, dtype=float)
    out: dict[str, list[int]] = {"ahead": [], "behind": []}
    for s in range(1, a.shape[1]):
        p = compare(a[:, s], c[:, s], maximize)["p_wilcoxon"]
        lead = np.median(a[:, s]) - np.median(c[:, s])
        if p is None or p >= alpha or lead == 0:
            continue
        out["ahead" if (lead > 0) == maximize else "behind"].append(s)
    return out


def steps_to_match(arm_median: npt.ArrayLike, constant_median: npt.ArrayLike, maximize: bool) -> list[int | None]:
    """Per step s: the first step at which the constant prior's median best-seen reaches the arm's at s
    (None: not within the campaign). The paper's "steps the constant prior needs to match"."""
    c = np.asarray(constant_median, dtype=float)
    out: list[int | None] = []
    for target in np.asarray(arm_median, dtype=float):
        reached = np.nonzero(c >= target if maximize else c <= target)[0]
        out.append(int(reached[0]) if reached.size else None)
    return out




def repeats(points: Sequence[Sequence[float]], ranges: Sequence[float]) -> tuple[int, int]:
    """(distinct settings, most evaluations of one setting) among a run's evaluated points, a point
    being the same setting as the first earlier one within SAME_SETTING of every range."""
    x = np.asarray(points, dtype=float)
    scale = SAME_SETTING * np.asarray(ranges, dtype=float)
    seen: list[np.ndarray] = []
    counts: list[int] = []
    for p in x:
        same = next((i for i, q in enumerate(seen) if np.all(np.abs(p - q) <= scale)), None)
        if same is None:
            seen.append(p)
            counts.append(1)
        else:
            counts[same] += 1
    return len(seen), max(counts, default=0)
