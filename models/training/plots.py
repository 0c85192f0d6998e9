"""The trainers' accuracy figure: predicted against simulated, one panel per model."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import torch

from models.metrics import agreement


def parity_plot(
    panels: Mapping[str, tuple[torch.Tensor, torch.Tensor]],
    path: Path,
    *,
    truth_label: str,
    model_label: str,
    limits: tuple[float, float],
    unit: str = "",
    mae_digits: int = 2,
) -> None:
    """One scatter per `panels` entry (name → (truth, predicted), each `[n]`) against the diagonal over
    `limits`, titled with its r and MAE (in `unit`), saved to `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.4), sharey=True, squeeze=False)
    low, high = limits
    for ax, (name, (truth, predicted)) in zip(axes[0], panels.items()):
        quality = agreement(predicted, truth)
        r = "–" if quality["r"] is None else f"{quality['r']:.2f}"
        mae = "–" if quality["mae"] is None else f"{quality['mae']:.{mae_digits}f}"
        ax.scatter(truth, predicted, s=2, alpha=0.3)
        ax.plot([low, high], [low, high], "k--", lw=0.8)
        ax.set(title=f"{name}\nr = {r}, MAE = {mae}{f' {unit}' if unit else ''}", xlabel=truth_label,
               xlim=(low, high), ylim=(min(low, float(predicted.min())), high))
    axes[0][0].set_ylabel(model_label)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
