"""The paper's two measures of a prior's quality: Pearson r and the mean absolute error."""

from __future__ import annotations

import statistics
from collections.abc import Sequence

import torch


def pearson(prediction: torch.Tensor, truth: torch.Tensor) -> float:
    p, t = prediction.double() - prediction.double().mean(), truth.double() - truth.double().mean()
    denominator = torch.sqrt((p * p).sum() * (t * t).sum())
    return float((p * t).sum() / denominator) if denominator > 0 else float("nan")


def mae(prediction: torch.Tensor, truth: torch.Tensor) -> float:
    return float((prediction.double() - truth.double()).abs().mean())


def spread(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for a single value), as the paper's "± spread"."""
    return statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else 0.0
