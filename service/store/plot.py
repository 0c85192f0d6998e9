"""A run at a glance: best-seen (feasible) objective per evaluation, the prior's prediction vs the measurement,
and, for a run with constraints, each constraint's value per evaluation beside its limit."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from service.store.db import Evaluation, RunRecord


def plot_run(run: RunRecord, evaluations: list[Evaluation], out: str | Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import yaml

    obs = [e for e in evaluations if e.observed and e.objective is not None]
    if not obs:
        raise ValueError(f"run {run.id} has no measured evaluations to plot")
    idx = np.array([e.idx for e in obs])
    y = np.array([e.objective for e in obs])
    feasible = np.array([e.feasible for e in obs])
    worst = -np.inf if run.direction == "maximize" else np.inf
    best = np.where(feasible, y, worst)
    best = np.maximum.accumulate(best) if run.direction == "maximize" else np.minimum.accumulate(best)
    best = np.where(np.isfinite(best), best, np.nan)  # no feasible point yet: no line
    initial = np.array([e.kind == "initial" for e in obs])
    constraints = yaml.safe_load(run.config_yaml).get("constraints") or []

    fig, axes = plt.subplots(1, 3 if constraints else 2, figsize=(16.5 if constraints else 11, 4.2))
    ax1, ax2 = axes[0], axes[1]
    ax1.plot(idx, best, "-", color="C0", lw=2, label="best seen (feasible)" if constraints else "best seen")
    if constraints and (~feasible).any():
        ax1.plot(idx[~feasible], y[~feasible], "x", color="C3", ms=7, label="a constraint violated")
    ax1.plot(idx[~initial], y[~initial], "o", color="C0", alpha=0.5, ms=4, label="measured (step)")
    ax1.plot(idx[initial], y[initial], "s", color="C2", ms=5, label="measured (initial)")
    ax1.set_xlabel("evaluation")
    ax1.set_ylabel(f"objective ({run.direction})")
    ax1.set_title(f"{run.config_name}  ·  run {run.id}")
    ax1.legend(loc="best", fontsize=8)
    ax1.grid(alpha=0.3)
    if _spans_decades(y):
        ax1.set_yscale("log")

    pred = [(e.prior_prediction, e.objective, e.idx) for e in obs if e.prior_prediction is not None]
    if pred:
        p, m, i = map(np.array, zip(*pred))
        sc = ax2.scatter(p, m, c=i, cmap="viridis", s=18)
        fig.colorbar(sc, ax=ax2, label="evaluation")
        lo, hi = float(min(p.min(), m.min())), float(max(p.max(), m.max()))
        ax2.plot([lo, hi], [lo, hi], "k--", lw=1, label="prediction = measurement")
        last = obs[-1]
        r = f"{last.prior_r:.2f}" if last.prior_r is not None else "n/a"
        mae = f"{last.prior_mae:.3g}" if last.prior_mae is not None else "n/a"
        ax2.set_title(f"prior vs machine: r = {r}, MAE = {mae}")
        ax2.legend(loc="best", fontsize=8)
        if _spans_decades(np.concatenate([p, m])):
            ax2.set_xscale("log")
            ax2.set_yscale("log")
    else:
        ax2.text(0.5, 0.5, "constant prior: no predictions", ha="center", va="center", transform=ax2.transAxes)
    ax2.set_xlabel("prior prediction")
    ax2.set_ylabel("measured objective")
    ax2.grid(alpha=0.3)
    if constraints:
        _plot_constraints(axes[2], obs, constraints)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _plot_constraints(ax, obs: list[Evaluation], constraints: list[dict]) -> None:
    """Each constraint's value per evaluation, relative to its limit (value / |limit|), violations marked."""
    for i, c in enumerate(constraints):
        below = c.get("below") is not None
        limit = c["below"] if below else c["above"]
        points = [(e.idx, e.constraints.get(c["name"]), e.held.get(c["name"], False)) for e in obs]
        points = [(j, v, ok) for j, v, ok in points if v is not None]
        if not points:
            continue
        j, v, ok = (np.array(a) for a in zip(*points))
        ax.plot(j, v, "-o", color=f"C{i}", ms=4, lw=1, label=f"{c['name']} ({'<' if below else '>'} {limit:g})")
        ax.plot(j[~ok], v[~ok], "x", color="C3", ms=8)
        ax.axhline(limit, color=f"C{i}", ls="--", lw=1)
    ax.set_xlabel("evaluation")
    ax.set_ylabel("constraint value (dashed: limit; x: violated)")
    ax.set_title("constraints")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)


def _spans_decades(v: np.ndarray) -> bool:
    """Beam sizes from a random start span decades: a log axis shows the end of the run too."""
    return bool(np.all(v > 0) and v.max() / v.min() > 10)
