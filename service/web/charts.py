"""The web view's figures as PNG bytes: a run at a glance (`service.store.plot.run_figure`), its variables
inside their bounds, and several runs' best seen overlaid."""

from __future__ import annotations

import io
import threading
from collections.abc import Sequence
from typing import Any

import numpy as np

from service.store.db import Evaluation, Event, RunRecord

_DRAWING = threading.RLock()  # matplotlib's font and text caches are shared: one figure at a time


def png(fig: Any) -> bytes:
    """The figure as PNG bytes, drawn under the module's lock (matplotlib's caches are shared)."""
    out = io.BytesIO()
    with _DRAWING:
        fig.savefig(out, format="png", dpi=90)
    return out.getvalue()


def run_png(run: RunRecord, evaluations: list[Evaluation], events: Sequence[Event]) -> bytes:
    """A run at a glance (service.store.plot.run_figure) as PNG bytes."""
    from service.store.plot import run_figure

    with _DRAWING:
        fig = run_figure(run, evaluations, events)
    return png(fig)


def variables_png(run: RunRecord, evaluations: list[Evaluation], variables: list[dict[str, Any]]) -> bytes:
    """Each variable's setpoint per evaluation as a fraction of its range (0 = low, 1 = high), and the
    box the next write may reach (max_travel around the last setting, inside the bounds)."""
    from matplotlib.figure import Figure

    with _DRAWING:
        fig = Figure(figsize=(12, 1.0 + 0.9 * len(variables)))
        axes = fig.subplots(len(variables), 1, sharex=True, squeeze=False)[:, 0]
        idx = np.array([e.idx for e in evaluations])
        for ax, v in zip(axes, variables, strict=True):
            lo, hi = float(v["low"]), float(v["high"])
            span = hi - lo or 1.0
            x = np.array([e.x.get(v["name"], np.nan) for e in evaluations], dtype=float)
            ax.axhspan(0, 1, color="C0", alpha=0.06)
            ax.plot(idx, (x - lo) / span, "o-", ms=3, lw=1, color="C0")
            if len(x) and np.isfinite(x[-1]) and v.get("max_travel") is not None and run.status == "running":
                reach = [max(x[-1] - v["max_travel"], lo), min(x[-1] + v["max_travel"], hi)]
                ax.fill_between([idx[-1], idx[-1] + 1], (reach[0] - lo) / span, (reach[1] - lo) / span,
                                color="C1", alpha=0.35, label="the next step's reach")
            ax.set_ylim(-0.08, 1.08)
            ax.set_yticks([0, 1], [f"{lo:.4g}", f"{hi:.4g}"], fontsize=7)
            ax.set_ylabel(v["name"], rotation=0, ha="right", va="center", fontsize=8)
            ax.grid(alpha=0.3)
        axes[-1].set_xlabel("evaluation")
        axes[0].set_title(f"variables inside their bounds  ·  run {run.id}")
        fig.tight_layout()
    return png(fig)


def overlay_png(runs: Sequence[tuple[RunRecord, list[Evaluation]]]) -> bytes:
    """The best seen (feasible) per evaluation of each run, on one axis."""
    from matplotlib.figure import Figure

    with _DRAWING:
        fig = Figure(figsize=(12, 5.5))
        ax = fig.subplots()
        for i, (run, evaluations) in enumerate(runs):
            obs = [e for e in evaluations if e.observed and e.objective is not None]
            y = np.array([e.objective if e.feasible else np.nan for e in obs], dtype=float)
            better = np.fmax if run.direction == "maximize" else np.fmin
            best = better.accumulate(y) if len(y) else y
            ax.step([e.idx for e in obs], best, where="post", lw=2, color=f"C{i % 10}",
                    label=f"{run.id}  {run.config_name}  ({run.status})")
        ax.set_xlabel("evaluation")
        ax.set_ylabel("best seen (feasible)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
    return png(fig)
