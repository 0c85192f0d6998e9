"""`heron runs list | show | export | plot`: look at what the daemon stored."""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import TYPE_CHECKING, Any

from service.store import location

if TYPE_CHECKING:
    from service.store.db import Evaluation, RunRecord, RunStore


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The actions of `heron runs`; --store may come before the action or after it."""
    # --store before or after the action: on `heron runs` itself and on each action (SUPPRESS: an action's
    # own default does not overwrite a --store given before it).
    store = argparse.ArgumentParser(add_help=False)
    store.add_argument("--store", default=argparse.SUPPRESS, help=location.HELP)
    parser.add_argument("--store", default=location.default_store(), help=location.HELP)
    sub = parser.add_subparsers(dest="action", required=True)
    sub.add_parser("list", parents=[store], help="one line per run")
    show = sub.add_parser("show", parents=[store], help="a run's events, snapshot, evaluations, writes and config")
    show.add_argument("run", nargs="?", help="run id or unique prefix (default: latest)")
    export = sub.add_parser("export", parents=[store],
                            help="a run's evaluations as CSV, Parquet, or CSV that Xopt takes as data")
    export.add_argument("run", nargs="?")
    export.add_argument("--format", choices=["csv", "parquet", "xopt"], default="csv",
                        help="xopt: columns named as in the VOCS of `heron config export`; "
                             "parquet needs pyarrow, Heron's 'export' extra (default csv)")
    export.add_argument("--out", help="file (default: <run id>.csv, .parquet or .xopt.csv)")
    plot = sub.add_parser("plot", parents=[store],
                          help="best seen, events, prior weight and r per evaluation; prior vs measurement (PNG)")
    plot.add_argument("run", nargs="?")
    plot.add_argument("--out", help="PNG (default: <run id>.png)")


def _when(t: float | None) -> str:
    return "-" if t is None else time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(t))


def _num(v: float | None, width: int, fmt: str = ".6g") -> str:
    return f"{'-' if v is None else format(v, fmt):>{width}}"


def _units(config: dict[str, Any]) -> tuple[list[tuple[str, str]], str, str]:
    """[(variable, unit)], the objective's name and its unit, from a stored config."""
    variables = [(v["name"], v.get("unit") or "") for v in config["variables"]]
    o = config["objective"]
    return variables, o.get("name", "objective"), o.get("unit") or ""


def _list(store: RunStore) -> int:
    print(f"{'run':<24} {'config':<16} {'status':<12} {'evals':>5} {'best':>12}  started (UTC)")
    for r in store.runs():
        best = "-" if r.best_objective is None else f"{r.best_objective:.6g}"
        print(f"{r.id:<24} {r.config_name:<16} {r.status:<12} {r.n_evaluations:>5} {best:>12}  {_when(r.started)}")
    return 0


def _show(store: RunStore, rec: RunRecord, evals: list[Evaluation]) -> int:
    import yaml

    from service.store.db import overhead_s

    config = yaml.safe_load(rec.config_yaml)
    variables, objective, unit = _units(config)
    print(f"run {rec.id}  config {rec.config_name}  status {rec.status}  dry_run {rec.dry_run}")
    print(f"started {_when(rec.started)}  ended {_when(rec.ended)}")
    print(f"message: {rec.message}")
    events = store.events(rec.id)
    if events:
        print("events (UTC):")
        for ev in events:
            note = f"  {ev.message}" if ev.message else ""
            print(f"  {_when(ev.t)}  {ev.kind:<12} after {ev.n_evaluations} evaluations{note}")
    print("snapshot:")
    for pv, v in store.snapshot(rec.id).items():
        print(f"  {pv} = {v:.9g}")
    print("variables: " + ", ".join(f"x{i + 1} {name}" + (f" [{u}]" if u else "")
                                    for i, (name, u) in enumerate(variables)))
    print(f"objective: y {objective}" + (f" [{unit}]" if unit else "") + f" ({rec.direction}); prior: its prediction;"
          " r, MAE: its Pearson r and mean |error| so far; w: its weight")
    print(f"evaluations ({len(evals)}):")
    head = "".join(f" {f'x{i + 1}':>11}" for i in range(len(variables)))
    print(f"  {'idx':>3} {'kind':<7} {'step':>4}{head} {'y':>12} {'prior':>12} {'r':>6} {'MAE':>10} {'w':>5}"
          f" {'time':>7}  {'constraints, flags' if config.get('constraints') else 'flags'}")
    for e in evals:
        xs = "".join(" " + _num(e.x.get(name), 11) for name, _ in variables)  # a wider number still parts
        step = "-" if e.kind == "initial" else str(e.step)
        flags = "; ".join(e.flags + ([] if e.observed else ["not observed"]))
        print(f"  {e.idx:>3} {e.kind:<7} {step:>4}{xs} {_num(e.objective, 12)} {_num(e.prior_prediction, 12)}"
              f" {_num(e.prior_r, 6, '.3f')} {_num(e.prior_mae, 10, '.4g')} {_num(e.prior_w, 5, '.2f')}"
              f" {e.timings.get('total', 0):>6.2f}s {_constraint_cells(e)}  {flags}".rstrip())
    _print_constraints(rec, evals)
    print(f"writes: {len(store.writes(rec.id))}")
    overheads = {e.idx: s for e in evals if e.kind == "step" and (s := overhead_s(e)) is not None}
    steps = [e for e in evals if e.idx in overheads]
    if steps:
        over = sorted(1e3 * s for s in overheads.values())
        part = {k: sorted(1e3 * e.timings.get(k, 0.0) for e in steps)[len(steps) // 2]
                for k in ("write", "measure", "store")}
        print(
            f"overhead per step beyond settling and engine compute: median {over[len(over) // 2]:.1f} ms, "
            f"max {over[-1]:.1f} ms over {len(over)} steps (medians: write {part['write']:.1f}, "
            f"measure {part['measure']:.1f}, store {part['store']:.1f} ms)"
        )
    print("config:")
    print("  " + rec.config_yaml.replace("\n", "\n  "))
    return 0


def _export_xopt(rec: RunRecord, evals: list[Evaluation], out: str) -> int:
    """Xopt's data: `Xopt.add_data(pandas.read_csv(out))`, or a generator's `add_data`."""
    import yaml

    from service.store.export import xopt_csv

    config = yaml.safe_load(rec.config_yaml)
    text, n = xopt_csv(evals, config)
    with open(out, "w", newline="") as f:
        f.write(text)
    skipped = len(evals) - n
    why = f" ({skipped} left out: not observed or no objective)" if skipped else ""
    print(f"{n} evaluations → {out}{why}")
    for c in config.get("constraints", []):
        if n and all(e.constraints.get(c["name"]) is None for e in evals if e.observed and e.objective is not None):
            print(f"constraint {c['name']}: not recorded in this run; its column is empty")
    return 0


def _constraint_cells(e: Evaluation) -> str:
    """`name v ok|VIOLATED` per constraint of one evaluation."""
    cells = [f"{n} {'-' if v is None else f'{v:.4g}'} {'ok' if e.held.get(n) else 'VIOLATED'}"
             for n, v in e.constraints.items()]
    return f" {', '.join(cells)}" if cells else ""


def _print_constraints(rec: RunRecord, evals: list[Evaluation]) -> None:
    import yaml

    constraints = yaml.safe_load(rec.config_yaml).get("constraints") or []
    if not constraints:
        return
    print("constraints:")
    for c in constraints:
        bound = f"below {c['below']:g}" if c.get("below") is not None else f"above {c['above']:g}"
        measured = [e for e in evals if c["name"] in e.held]
        violated = sum(not e.held[c["name"]] for e in measured)
        critical = ", critical" if c.get("critical") else ""
        print(f"  {c['name']}: must stay {bound}{critical}; violated in {violated} of {len(measured)} evaluations")
    feasible = sum(e.feasible for e in evals if e.held)
    print(f"  feasible evaluations: {feasible} of {len(evals)}; best (feasible) objective "
          f"{'-' if rec.best_objective is None else f'{rec.best_objective:.6g}'}")


def _export(rec: RunRecord, evals: list[Evaluation], fmt: str, out: str | None) -> int:
    from service.store.export import heron_csv, heron_parquet

    if fmt == "xopt":
        return _export_xopt(rec, evals, out or f"{rec.id}.xopt.csv")
    out = out or f"{rec.id}.{fmt}"
    if fmt == "csv":
        with open(out, "w", newline="") as f:
            f.write(heron_csv(evals))
    else:
        data = heron_parquet(evals)  # first: without pyarrow, no empty file is left behind
        with open(out, "wb") as b:
            b.write(data)
    print(f"{len(evals)} evaluations → {out}")
    return 0


def _plot(store: RunStore, rec: RunRecord, evals: list[Evaluation], out: str | None) -> int:
    from service.store.plot import plot_run

    if not any(e.observed and e.objective is not None for e in evals):
        print(f"run {rec.id} has no measured evaluations to plot ({len(evals)} stored, status {rec.status})",
              file=sys.stderr)
        return 1
    path = plot_run(rec, evals, out or f"{rec.id}.png", events=store.events(rec.id))
    print(f"plot → {path}")
    return 0


def run(args: argparse.Namespace) -> int:
    """Run the action on the store; 1 if there is no store, no such run, or nothing to plot."""
    from service.store.db import RunStore

    if not os.path.exists(args.store):
        print(f"no run store at {args.store}", file=sys.stderr)
        return 1
    store = RunStore(args.store, read_only=True)  # every action reads: a store the daemon writes is left as it is
    try:
        if args.action == "list":
            return _list(store)
        try:
            rec = store.run(args.run)
        except KeyError as err:
            print(err.args[0], file=sys.stderr)
            return 1
        evals = store.evaluations(rec.id)
        if args.action == "show":
            return _show(store, rec, evals)
        if args.action == "export":
            return _export(rec, evals, args.format, args.out)
        return _plot(store, rec, evals, args.out)
    finally:
        store.close()
