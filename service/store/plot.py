"""A run at a glance: the objective and the best seen (feasible) per evaluation with the run's events, the
prior's weight and correlation per evaluation, the prior's prediction against the measurement, and, for a
run with constraints, each constraint's value per evaluation beside its limit.

The best seen, w and r hold from one evaluation to the next, so they are drawn as steps. Events
(STOP, RESUME, ABORT, FAULT, ...) are vertical lines after the evaluation at which they happened.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from service.store.db import Evaluation, Event, RunRecord

# Event kinds (run statuses) as an operator knows them; "started" and "done" are the plot's own ends.
EVENT_LABELS = {"running": "RESUME", "stopped": "STOP", "aborted": "ABORT", "fault": "FAULT",
                "restored": "RESTORE", "interrupted": "INTERRUPTED"}
EVENT_COLORS = {"RESUME": "C2", "STOP": "C1", "ABORT": "C3", "FAULT": "red", "RESTORE": "C7", "INTERRUPTED": "C4"}


def event_marks(events: Sequence[Event]) -> list[tuple[float, list[str]]]:
    """(x, labels) where events happened: just after the last evaluation stored before them; the events
    between the same two evaluations share one mark, and an event repeated there is named once."""
    marks: list[tuple[float, list[str]]] = []
    for ev in events:
        label = EVENT_LABELS.get(ev.kind)
        if label is None:
            continue
        x = ev.n_evaluations - 0.5
        if marks and marks[-1][0] == x:
            if marks[-1][1][-1] != label:
                marks[-1][1].append(label)
        else:
            marks.append((x, [label]))
    return marks


def plot_run(
    run: RunRecord, evaluations: list[Evaluation], out: str | Path, events: Sequence[Event] = ()
) -> Path:
    """The run's figure (`run_figure`) as a PNG file at `out`."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    run_figure(run, evaluations, events).savefig(out, dpi=110)
    return out


def run_figure(run: RunRecord, evaluations: list[Evaluation], events: Sequence[Event] = ()) -> Any:
    """The figure the module docstring describes (a matplotlib Figure, made without pyplot, so that a
    server may draw one per request)."""
    import yaml
    from matplotlib.figure import Figure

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

    rows = 3 if constraints else 2
    fig = Figure(figsize=(12, 10 if constraints else 7.5))
    grid = fig.add_gridspec(rows, 2, height_ratios=[3, 2, 2][:rows], width_ratios=[3, 2])
    ax1 = fig.add_subplot(grid[0, 0])
    ax_w = fig.add_subplot(grid[1, 0], sharex=ax1)
    ax2 = fig.add_subplot(grid[:, 1])

    ax1.step(idx, best, where="post", color="C0", lw=2, label="best seen (feasible)" if constraints else "best seen")
    if constraints and (~feasible).any():
        ax1.plot(idx[~feasible], y[~feasible], "x", color="C3", ms=7, label="a constraint violated")
    ax1.plot(idx[~initial], y[~initial], "o", color="C0", alpha=0.5, ms=4, label="measured (step)")
    ax1.plot(idx[initial], y[initial], "s", color="C2", ms=5, label="measured (initial)")
    ax1.set_ylabel(f"objective ({run.direction})")
    ax1.set_title(f"{run.config_name}  ·  run {run.id}  ·  {run.status}")
    ax1.grid(alpha=0.3)
    if _spans_decades(y):
        ax1.set_yscale("log")
    for x, labels in event_marks(events):
        color = EVENT_COLORS[labels[-1]]  # where the run went on from there
        for ax in (ax1, ax_w):
            ax.axvline(x, color=color, ls="--", lw=1.2)
        ax1.annotate(" → ".join(labels), (x, 1.0), xycoords=("data", "axes fraction"), xytext=(3, -6),
                     textcoords="offset points", color=color, fontsize=8, rotation=90, va="top")
    ax1.legend(loc="best", fontsize=8)

    _plot_weight(ax_w, evaluations)
    _plot_prior_vs_machine(fig, ax2, obs)
    if constraints:
        ax_c = fig.add_subplot(grid[2, 0], sharex=ax1)
        _plot_constraints(ax_c, obs, constraints)
        for x, labels in event_marks(events):
            ax_c.axvline(x, color=EVENT_COLORS[labels[-1]], ls="--", lw=1.2)
    fig.tight_layout()
    return fig


def _plot_weight(ax: Any, evaluations: list[Evaluation]) -> None:
    """The prior's weight w and correlation r per evaluation."""
    every = np.array([e.idx for e in evaluations])
    drawn = False
    traces = (("prior_w", "w (prior weight)", "C4"), ("prior_r", "r (Pearson, prior vs measured)", "C2"))
    for key, name, color in traces:
        values = np.array([np.nan if getattr(e, key) is None else getattr(e, key) for e in evaluations], dtype=float)
        if np.isfinite(values).any():
            ax.step(every, values, where="post", color=color, lw=1.8, label=name)
            drawn = True
    ax.set_ylim(-1.05, 1.05)
    ax.axhline(0, color="k", lw=0.6)
    ax.set_xlabel("evaluation")
    ax.set_ylabel("w, r")
    ax.grid(alpha=0.3)
    if drawn:
        ax.legend(loc="lower right", fontsize=8)
    else:
        ax.text(0.5, 0.5, "no prior weight or correlation recorded", ha="center", va="center", transform=ax.transAxes)


def _plot_prior_vs_machine(fig: Any, ax: Any, obs: list[Evaluation]) -> None:
    """The prior's prediction against the measurement at each measured evaluation, coloured by its index."""
    pred = [(e.prior_prediction, e.objective, e.idx) for e in obs if e.prior_prediction is not None]
    if pred:
        p, m, i = map(np.array, zip(*pred))
        sc = ax.scatter(p, m, c=i, cmap="viridis", s=18)
        fig.colorbar(sc, ax=ax, label="evaluation")
        lo, hi = float(min(p.min(), m.min())), float(max(p.max(), m.max()))
        ax.plot([lo, hi], [lo, hi], "k--", lw=1, label="prediction = measurement")
        last = obs[-1]
        r = f"{last.prior_r:.2f}" if last.prior_r is not None else "n/a"
        mae = f"{last.prior_mae:.3g}" if last.prior_mae is not None else "n/a"
        ax.set_title(f"prior vs machine: r = {r}, MAE = {mae}")
        ax.legend(loc="best", fontsize=8)
        if _spans_decades(np.concatenate([p, m])):
            ax.set_xscale("log")
            ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "constant prior: no predictions", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("prior prediction")
    ax.set_ylabel("measured objective")
    ax.grid(alpha=0.3)


def _plot_constraints(ax: Any, obs: list[Evaluation], constraints: list[dict[str, Any]]) -> None:
    """Each constraint's value per evaluation with its limit (dashed), violations marked."""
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
