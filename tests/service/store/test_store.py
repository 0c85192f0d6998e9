import math
import sqlite3

import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from service.cli import main
from service.machine import WriteRecord
from service.store import Evaluation, RunStore


def fill(path):
    store = RunStore(path)
    run = store.create_run("toy", "objective:\n  direction: minimize\n", direction="minimize")
    store.save_snapshot(run, {"A": 0.5, "B": -1.0})
    store.log_writes(run, [WriteRecord("A", 0.5, 0.7, "step 1", False, 1.0)])
    for i, y in enumerate([3.0, 2.0, math.nan, 2.5]):
        store.add_evaluation(
            run,
            Evaluation(
                idx=i,
                step=i,
                kind="initial" if i == 0 else "step",
                x={"A": 0.1 * i, "B": 0.0},
                objective=y,
                observed=math.isfinite(y),
                prior_prediction=y + 0.1,
                prior_w=1.0,
                timings={"total": 0.1},
            ),
        )
    return store, run


def test_everything_committed_is_read_back_by_a_fresh_connection(tmp_path):
    store, run = fill(tmp_path / "runs.sqlite")
    other = RunStore(tmp_path / "runs.sqlite")  # as `heron runs` would, while the daemon holds the file
    rec = other.run()
    assert rec.id == run and rec.n_evaluations == 4 and rec.best_objective == 2.0 and rec.status == "running"
    assert other.snapshot(run) == {"A": 0.5, "B": -1.0}
    assert [(w.pv, w.old, w.new, w.reason) for w in other.writes(run)] == [("A", 0.5, 0.7, "step 1")]
    evals = other.evaluations(run)
    assert [e.objective for e in evals][:2] == [3.0, 2.0] and evals[2].objective is None and not evals[2].observed
    assert sqlite3.connect(tmp_path / "runs.sqlite").execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert other.mark_interrupted() == [run] and other.run(run[:10]).status == "interrupted"


def test_runs_cli_lists_exports_and_plots(tmp_path, capsys):
    store, run = fill(tmp_path / "runs.sqlite")
    db = str(tmp_path / "runs.sqlite")
    assert main(["runs", "--store", db, "list"]) == 0
    assert run in capsys.readouterr().out
    assert main(["runs", "--store", db, "show", run[:12]]) == 0
    assert "A = 0.5" in capsys.readouterr().out
    assert main(["runs", "--store", db, "export", "--out", str(tmp_path / "r.csv")]) == 0
    assert pacsv.read_csv(tmp_path / "r.csv").column("x:A").to_pylist() == pytest.approx([0.0, 0.1, 0.2, 0.3])
    assert main(["runs", "--store", db, "export", "--format", "parquet", "--out", str(tmp_path / "r.parquet")]) == 0
    assert pq.read_table(tmp_path / "r.parquet").num_rows == 4
    assert main(["runs", "--store", db, "plot", "--out", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 10_000
    assert main(["runs", "--store", db, "show", "nope"]) == 1
