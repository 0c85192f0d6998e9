"""`heron runs list | show | export | plot`: look at what the daemon stored."""

from __future__ import annotations

import argparse
import os
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from service.store.db import Evaluation, RunRecord


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--store", default=os.environ.get("HERON_STORE", "heron-runs.sqlite"),
                        help="run store (default: $HERON_STORE or ./heron-runs.sqlite)")
    sub = parser.add_subparsers(dest="action", required=True)
    sub.add_parser("list", help="one line per run")
    show = sub.add_parser("show", help="a run's config, snapshot, evaluations and writes")
    show.add_argument("run", nargs="?", help="run id or unique prefix (default: latest)")
    export = sub.add_parser("export", help="a run's evaluations as CSV, Parquet, or CSV that Xopt takes as data")
    export.add_argument("run", nargs="?")
    export.add_argument("--format", choices=["csv", "parquet", "xopt"], default="csv",
                        help="xopt: columns named as in the VOCS of `heron config export` (default csv)")
    export.add_argument("--out", help="file (default: <run id>.csv, .parquet or .xopt.csv)")
    plot = sub.add_parser("plot", help="best-seen vs step, and prior prediction vs measurement (PNG)")
    plot.add_argument("run", nargs="?")
    plot.add_argument("--out", help="PNG (default: <run id>.png)")


def _when(t: float | None) -> str:
    return "-" if t is None else time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(t))


def _export_xopt(rec: RunRecord, evals: list[Evaluation], out: str) -> int:
    """Xopt's data: `Xopt.add_data(pandas.read_csv(out))`, or a generator's `add_data`."""
    import csv

    import yaml

    from service.store.db import xopt_columns, xopt_rows

    config = yaml.safe_load(rec.config_yaml)
    rows = xopt_rows(evals, config)
    with open(out, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[col for col, _, _ in xopt_columns(config)])
        writer.writeheader()
        writer.writerows({k: "" if v is None else repr(v) for k, v in row.items()} for row in rows)
    skipped = len(evals) - len(rows)
    why = f" ({skipped} left out: not observed or no objective)" if skipped else ""
    print(f"{len(rows)} evaluations → {out}{why}")
    for c in config.get("constraints", []):
        if rows and all(row[c["name"]] is None for row in rows):
            print(f"constraint {c['name']}: not recorded in this run; its column is empty")
    return 0


def _constraint_cells(e: Evaluation) -> str:
    """`  name v ok|VIOLATED` per constraint of one evaluation."""
    cells = [f"{n} {'-' if v is None else f'{v:.4g}'} {'ok' if e.held.get(n) else 'VIOLATED'}"
             for n, v in e.constraints.items()]
    return f"  {', '.join(cells)}" if cells else ""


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


def run(args: argparse.Namespace) -> int:
    from service.store.db import RunStore, evaluation_rows, overhead_s

    if not os.path.exists(args.store):
        print(f"no run store at {args.store}")
        return 1
    store = RunStore(args.store)
    try:
        if args.action == "list":
            print(f"{'run':<24} {'config':<16} {'status':<12} {'evals':>5} {'best':>12}  started (UTC)")
            for r in store.runs():
                best = "-" if r.best_objective is None else f"{r.best_objective:.6g}"
                print(
                    f"{r.id:<24} {r.config_name:<16} {r.status:<12} {r.n_evaluations:>5} {best:>12}  {_when(r.started)}"
                )
            return 0
        try:
            rec = store.run(args.run)
        except KeyError as err:
            print(err.args[0])
            return 1
        evals = store.evaluations(rec.id)
        if args.action == "show":
            print(f"run {rec.id}  config {rec.config_name}  status {rec.status}  dry_run {rec.dry_run}")
            print(f"started {_when(rec.started)}  ended {_when(rec.ended)}")
            print(f"message: {rec.message}")
            print("snapshot:")
            for pv, v in store.snapshot(rec.id).items():
                print(f"  {pv} = {v:.9g}")
            print(f"evaluations ({len(evals)}):")
            for e in evals:
                y = "-" if e.objective is None else f"{e.objective:.6g}"
                w = "-" if e.prior_w is None else f"{e.prior_w:.2f}"
                flags = f"  [{'; '.join(e.flags)}]" if e.flags else ""
                print(
                    f"  {e.idx:>3} {e.kind:<7} step {e.step:>3}  y {y:>12}  w {w}"
                    f"  {e.timings.get('total', 0):.2f} s{_constraint_cells(e)}{flags}"
                )
            _print_constraints(rec, evals)
            print(f"writes: {len(store.writes(rec.id))}")
            overheads = {e.idx: s for e in evals if e.kind == "step" and (s := overhead_s(e)) is not None}
            steps = [e for e in evals if e.idx in overheads]
            if steps:
                over = sorted(1e3 * s for s in overheads.values())
                part = {
                    k: sorted(1e3 * e.timings.get(k, 0.0) for e in steps)[len(steps) // 2]
                    for k in ("write", "measure", "store")
                }
                print(
                    f"overhead per step beyond settling and engine compute: median {over[len(over) // 2]:.1f} ms, "
                    f"max {over[-1]:.1f} ms over {len(over)} steps (medians: write {part['write']:.1f}, "
                    f"measure {part['measure']:.1f}, store {part['store']:.1f} ms)"
                )
            print("config:")
            print("  " + rec.config_yaml.replace("\n", "\n  "))
            return 0
        if args.action == "export" and args.format == "xopt":
            return _export_xopt(rec, evals, args.out or f"{rec.id}.xopt.csv")
        if args.action == "export":
            out = args.out or f"{rec.id}.{args.format}"
            rows = evaluation_rows(evals)
            import pyarrow as pa

            table = pa.Table.from_pylist(rows)
            if args.format == "csv":
                import pyarrow.csv as pacsv

                pacsv.write_csv(table, out)
            else:
                import pyarrow.parquet as pq

                pq.write_table(table, out)
            print(f"{len(rows)} evaluations → {out}")
            return 0
        from service.store.plot import plot_run

        out = plot_run(rec, evals, args.out or f"{rec.id}.png")
        print(f"plot → {out}")
        return 0
    finally:
        store.close()
