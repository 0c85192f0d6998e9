"""Figures in the paper's style: median best-seen per step with a 90 % band, one colour per prior."""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.ticker import FuncFormatter, MaxNLocator

from benchmarks.campaign.stats import band


def _sparse_log_label(value: float, _position: int) -> str:
    """Plain numbers at 1, 2, 3 and 5 times a power of ten; the other log ticks stay unlabelled."""
    if value <= 0:
        return ""
    mantissa = value / 10 ** math.floor(math.log10(value))
    return f"{value:g}" if round(mantissa, 6) in (1, 2, 3, 5) else ""


def plot_best_seen(
    curves: Mapping[str, Sequence[Sequence[float]]],
    constant: Sequence[str],
    title: str,
    ylabel: str,
    path: Path,
    logy: bool = False,
) -> Path:
    """``curves``: arm label → runs × steps best-seen values (step 0 = after the initial points)."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=130)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, runs) in enumerate(curves.items()):
        summary = band(runs)
        steps = range(len(summary["median"]))
        colour = colours[i % len(colours)]
        ax.plot(steps, summary["median"], color=colour, ls="--" if label in constant else "-",
                lw=1.8, label=f"{label} (n={len(runs)})")
        ax.fill_between(steps, summary["low"], summary["high"], color=colour, alpha=0.18, lw=0)
    ax.set_xlabel("step")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel(ylabel)
    if logy:
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(FuncFormatter(_sparse_log_label))
        ax.yaxis.set_minor_formatter(FuncFormatter(_sparse_log_label))
    ax.set_title("\n".join(textwrap.fill(line, 70) for line in title.splitlines()), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, frameon=False)
    fig.text(0.99, 0.005, "lines: median best seen; bands: 5th–95th percentile", ha="right", fontsize=6.5,
             color="0.4")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_scaling(result: dict, path: Path) -> Path:
    """GP prediction time / NN inference time against n, log-log, median with min–max whiskers."""
    import numpy as np

    nn = result["nn_inference_median_s"]
    n = [row["n"] for row in result["rows"]]
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=130)
    for key, label, style in (("gp_s", f"GP on n points ({result['dimension']}-D)", "o-"),
                              ("gp_nn_prior_s", f"GP ({result['n_local']} points) + NN prior", "s--")):
        t = [np.asarray(row[key]) / nn for row in result["rows"]]
        med = [np.median(v) for v in t]
        err = [[m - v.min() for m, v in zip(med, t)], [v.max() - m for m, v in zip(med, t)]]
        ax.errorbar(n, med, yerr=err, fmt=style, ms=4, capsize=2, label=label)
    ax.axhline(1.0, color="0.5", lw=1, ls=":", label="NN inference alone")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("training points n (historical data)")
    ax.set_ylabel(f"prediction time on {result['n_test']} points / NN inference time")
    ax.set_title(f"GP prediction scaling (NN inference {nn * 1e3:.2f} ms, 1 thread)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, frameon=False)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
