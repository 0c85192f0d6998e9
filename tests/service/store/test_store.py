import csv
import math
import sqlite3
import subprocess
import sys

import pyarrow.parquet as pq
import pytest
import yaml

from service import __version__
from service.cli import main
from service.machine import WriteRecord
from service.store import Evaluation, RunStore
from service.store.plot import event_marks

CONFIG = {
    "variables": [{"name": "A", "unit": "kG", "low": -1.0, "high": 1.0}, {"name": "B", "low": -2.0, "high": 0.0}],
    "objective": {"name": "size", "unit": "mm", "direction": "minimize", "pvs": {"y": "Y"}, "expression": "y"},
}


def fill(path):
    store = RunStore(path)
    run = store.create_run("toy", yaml.safe_dump(CONFIG), direction="minimize")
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
                prior_r=None if i < 2 else 0.5 * i - 1.0,
                prior_mae=None if i < 2 else 0.1 * i,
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
    assert sqlite3.connect(tmp_path / "runs.sqlite").execute("PRAGMA journal_mode").fetchone()[0] == "delete"  # no -shm
    assert other.mark_interrupted() == [run] and other.run(run[:10]).status == "interrupted"


def test_a_read_only_store_reads_what_the_daemon_writes_and_can_write_nothing(tmp_path):
    with pytest.raises(FileNotFoundError, match="no run store"):
        RunStore(tmp_path / "missing.sqlite", read_only=True)
    assert not (tmp_path / "missing.sqlite").exists()  # not created
    store, run = fill(tmp_path / "runs.sqlite")
    viewer = RunStore(tmp_path / "runs.sqlite", read_only=True)
    assert viewer.run().id == run and len(viewer.evaluations(run)) == 4
    store.set_status(run, "done", "finished", ended=True)  # the daemon goes on writing beside it
    assert viewer.run(run).status == "done"
    with pytest.raises(sqlite3.OperationalError, match="readonly"):
        viewer.set_status(run, "fault")
    assert store.run(run).status == "done"


def test_runs_cli_lists_exports_and_plots(tmp_path, capsys):
    store, run = fill(tmp_path / "runs.sqlite")
    db = str(tmp_path / "runs.sqlite")
    assert main(["runs", "--store", db, "list"]) == 0
    assert run in capsys.readouterr().out
    assert main(["runs", "--store", db, "show", run[:12]]) == 0
    assert "A = 0.5" in capsys.readouterr().out
    assert main(["runs", "--store", db, "export", "--out", str(tmp_path / "r.csv")]) == 0
    with open(tmp_path / "r.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [float(r["x:A"]) for r in rows] == pytest.approx([0.0, 0.1, 0.2, 0.3])
    assert [r["objective"] for r in rows] == ["3.0", "2.0", "", "2.5"] and rows[2]["observed"] == "False"
    assert main(["runs", "--store", db, "export", "--format", "parquet", "--out", str(tmp_path / "r.parquet")]) == 0
    assert pq.read_table(tmp_path / "r.parquet").num_rows == 4
    assert main(["runs", "--store", db, "plot", "--out", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 10_000
    assert main(["runs", "--store", db, "show", "nope"]) == 1


def test_flags_are_taken_before_or_after_the_action(tmp_path, capsys):
    store, run = fill(tmp_path / "runs.sqlite")
    db = str(tmp_path / "runs.sqlite")
    assert main(["runs", "list", "--store", db]) == 0
    assert run in capsys.readouterr().out
    assert main(["runs", "show", run[:12], "--store", db]) == 0
    assert f"run {run}" in capsys.readouterr().out
    assert main(["runs", "export", "--store", db, "--out", str(tmp_path / "r.csv")]) == 0
    assert main(["runs", "--store", str(tmp_path / "none.sqlite"), "list", "--store", db]) == 0  # the last one given
    assert run in capsys.readouterr().out
    assert main(["runs", "list"]) == 1 and "no run store at heron-runs.sqlite" in capsys.readouterr().err


def test_show_lists_x_y_units_prior_r_mae_and_w_per_evaluation(tmp_path, capsys):
    store, run = fill(tmp_path / "runs.sqlite")
    store.set_status(run, "stopped", "stopped after 3 steps", ended=True)
    assert main(["runs", "--store", str(tmp_path / "runs.sqlite"), "show"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "variables: x1 A [kG], x2 B" in out
    assert any(line.startswith("objective: y size [mm] (minimize)") for line in out)
    head = next(i for i, line in enumerate(out) if line.lstrip().startswith("idx"))
    assert out[head].split() == ["idx", "kind", "step", "x1", "x2", "y", "prior", "r", "MAE", "w", "time", "flags"]
    rows = [line.split() for line in out[head + 1:head + 5]]
    assert rows[0] == ["0", "initial", "-", "0", "0", "3", "3.1", "-", "-", "1.00", "0.10s"]
    assert rows[1] == ["1", "step", "1", "0.1", "0", "2", "2.1", "-", "-", "1.00", "0.10s"]
    assert rows[2] == ["2", "step", "2", "0.2", "0", "-", "-", "0.000", "0.2", "1.00", "0.10s", "not", "observed"]
    assert rows[3] == ["3", "step", "3", "0.3", "0", "2.5", "2.6", "0.500", "0.3", "1.00", "0.10s"]
    events = out[out.index("events (UTC):") + 1:out.index("snapshot:")]
    assert [e.split()[2] for e in events] == ["started", "stopped"]
    assert events[1].endswith("after 4 evaluations  stopped after 3 steps")


def test_plot_marks_the_runs_events_and_an_empty_run_is_refused_plainly(tmp_path, capsys):
    store, run = fill(tmp_path / "runs.sqlite")
    store.set_status(run, "aborted", "aborted at step 1", ended=True)
    store.set_status(run, "running", "resumed")
    store.set_status(run, "fault", "FAULT: IOC gone; restoring the snapshot", ended=True)
    store.set_status(run, "fault", "FAULT: IOC gone; snapshot restored")
    assert event_marks(store.events(run)) == [(3.5, ["ABORT", "RESUME", "FAULT"])]
    db = str(tmp_path / "runs.sqlite")
    assert main(["runs", "--store", db, "plot", "--out", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 10_000
    empty = store.create_run("toy", yaml.safe_dump(CONFIG))
    capsys.readouterr()
    assert main(["runs", "--store", db, "plot", empty, "--out", str(tmp_path / "e.png")]) == 1
    assert capsys.readouterr().err == f"run {empty} has no measured evaluations to plot (0 stored, status running)\n"
    assert not (tmp_path / "e.png").exists()
    assert main(["runs", "--store", db, "show", empty]) == 0 and "evaluations (0):" in capsys.readouterr().out


def test_a_closed_pipe_ends_the_output_quietly(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite")
    run = store.create_run("toy", yaml.safe_dump(CONFIG))
    for i in range(1500):  # far more than a pipe holds: the writer meets the closed pipe mid-output
        store.add_evaluation(run, Evaluation(idx=i, step=i, kind="step", x={"A": 0.0, "B": -1.0}, objective=1.0,
                                             observed=True))
    done = subprocess.run(
        ["bash", "-c", f'"{sys.executable}" -m service.cli runs --store "{tmp_path / "runs.sqlite"}" show | head -n 1;'
         ' echo "rc=${PIPESTATUS[0]}" >&2'], capture_output=True, text=True, timeout=120, check=True)
    assert done.stdout == f"run {run}  config toy  status running  dry_run False\n"
    assert done.stderr == "rc=141\n"  # no traceback: the reader left, the writer stopped


def test_version_and_a_missing_optional_package(tmp_path, capsys, monkeypatch):
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0 and capsys.readouterr().out == f"heron {__version__}\n"
    fill(tmp_path / "runs.sqlite")
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # as if the export extra were not installed
    monkeypatch.chdir(tmp_path)  # where the export would go
    assert main(["runs", "--store", str(tmp_path / "runs.sqlite"), "export", "--format", "parquet"]) == 2
    assert not list(tmp_path.glob("*.parquet"))  # nothing half-written
    # what a wheel user can install too: the requirement itself, as pyproject.toml declares it
    assert capsys.readouterr().err == (
        "heron runs: needs the optional package pyarrow (Heron's 'export' extra): pip install 'pyarrow>=20'\n")


# --- constraints ------------------------------------------------------------------------------

CONSTRAINED = {**CONFIG, "constraints": [{"name": "loss", "pv": "L", "below": 0.5, "critical": False},
                                         {"name": "charge", "pvs": {"q": "Q"}, "expression": "2 * q", "above": 1.0}]}
# (objective, loss, charge): the best objective (1.0) violates loss; the best feasible one is 2.0
CONSTRAINED_EVALS = [(3.0, 0.1, 2.0), (1.0, 0.9, 2.0), (2.0, 0.2, 1.5), (1.5, 0.3, None)]


def fill_constrained(path):
    store = RunStore(path)
    run = store.create_run("toy", yaml.safe_dump(CONSTRAINED), direction="minimize")
    for i, (y, loss, charge) in enumerate(CONSTRAINED_EVALS):
        values = {"loss": loss, "charge": charge}
        held = {"loss": loss < 0.5, "charge": charge is not None and charge > 1.0}
        quality = {"loss": {"prior_w": 0.1 * i, "prior_r": None if i < 2 else 0.9, "prior_mae": math.nan}}
        store.add_evaluation(run, Evaluation(idx=i, step=i, kind="step", x={"A": 0.1 * i, "B": 0.0}, objective=y,
                                             observed=True, constraints=values, held=held, constraint_priors=quality,
                                             channel_values={"L": loss, "Q": 0.5 * (charge or math.nan)}))
    return store, run


def test_constraint_values_are_stored_per_evaluation_and_best_counts_only_feasible_points(tmp_path):
    _, run = fill_constrained(tmp_path / "runs.sqlite")
    other = RunStore(tmp_path / "runs.sqlite")
    evals = other.evaluations(run)
    assert [e.constraints for e in evals] == [{"loss": loss, "charge": charge} for _, loss, charge in CONSTRAINED_EVALS]
    assert [e.held for e in evals][1] == {"loss": False, "charge": True}
    assert [e.feasible for e in evals] == [True, False, True, False]
    assert evals[3].constraint_priors == {"loss": {"prior_w": pytest.approx(0.3), "prior_r": 0.9, "prior_mae": None}}
    assert other.run(run).best_objective == 2.0  # not 1.0 (loss violated) nor 1.5 (charge not measured)
    assert [r.best_objective for r in other.runs()] == [2.0]


def test_show_export_and_plot_include_the_constraints(tmp_path, capsys):
    _, run = fill_constrained(tmp_path / "runs.sqlite")
    db = str(tmp_path / "runs.sqlite")
    assert main(["runs", "--store", db, "show"]) == 0
    out = capsys.readouterr().out
    assert next(line for line in out.splitlines() if line.lstrip().startswith("idx")).endswith("constraints, flags")
    assert "loss 0.9 VIOLATED, charge 2 ok" in out and "loss 0.3 ok, charge - VIOLATED" in out
    assert "  loss: must stay below 0.5; violated in 1 of 4 evaluations" in out
    assert "  charge: must stay above 1; violated in 1 of 4 evaluations" in out
    assert "  feasible evaluations: 2 of 4; best (feasible) objective 2" in out
    assert main(["runs", "--store", db, "export", "--out", str(tmp_path / "r.csv")]) == 0
    with open(tmp_path / "r.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["con:loss"] for r in rows] == ["0.1", "0.9", "0.2", "0.3"] and rows[3]["con:charge"] == ""
    assert [r["feasible"] for r in rows] == ["True", "False", "True", "False"]
    assert [r["held:loss"] for r in rows] == ["True", "False", "True", "True"]
    assert [r["con_prior_r:loss"] for r in rows] == ["", "", "0.9", "0.9"] and "con_prior_w:charge" not in rows[0]
    assert main(["runs", "--store", db, "export", "--format", "xopt", "--out", str(tmp_path / "x.csv")]) == 0
    with open(tmp_path / "x.csv", newline="") as f:
        xopt = list(csv.DictReader(f))
    assert [r["loss"] for r in xopt] == ["0.1", "0.9", "0.2", "0.3"] and [r["charge"] for r in xopt][2] == "1.5"
    capsys.readouterr()
    assert main(["runs", "--store", db, "plot", "--out", str(tmp_path / "r.png")]) == 0
    assert (tmp_path / "r.png").stat().st_size > 10_000


# The evaluations table as stores before constraints wrote it (no constraints column).
OLD_EVALUATIONS = """
CREATE TABLE evaluations (
    run_id TEXT NOT NULL REFERENCES runs(id), idx INTEGER NOT NULL, step INTEGER NOT NULL, kind TEXT NOT NULL,
    t REAL NOT NULL, x TEXT NOT NULL, readbacks TEXT NOT NULL, channel_values TEXT NOT NULL, objective REAL,
    severity TEXT NOT NULL, flags TEXT NOT NULL, observed INTEGER NOT NULL, prior_prediction REAL,
    prior_w REAL, prior_r REAL, prior_mae REAL, timings TEXT NOT NULL, PRIMARY KEY (run_id, idx)
);
"""


def test_a_store_from_before_constraints_is_migrated_and_its_runs_read_as_unconstrained(tmp_path):
    path = tmp_path / "old.sqlite"
    store = RunStore(path)
    run = store.create_run("toy", yaml.safe_dump(CONFIG), direction="minimize")
    store.close()
    db = sqlite3.connect(path)
    db.execute("DROP TABLE evaluations")
    db.executescript(OLD_EVALUATIONS)
    for i, y in enumerate([3.0, 1.0]):
        db.execute("INSERT INTO evaluations VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)",
                   (run, i, i, "step", 0.0, '{"A": 0.0, "B": 0.0}', "{}", "{}", y, "{}", "[]", 1, None, None, None,
                    None, "{}"))
    db.commit()
    db.close()
    migrated = RunStore(path)
    evals = migrated.evaluations(run)
    assert [(e.objective, e.constraints, e.held, e.feasible) for e in evals] == [(3.0, {}, {}, True),
                                                                                 (1.0, {}, {}, True)]
    assert migrated.run(run).best_objective == 1.0
    migrated.add_evaluation(run, Evaluation(idx=2, step=2, kind="step", x={"A": 0.1, "B": 0.0}, objective=0.5,
                                            observed=True, constraints={"loss": 0.9}, held={"loss": False}))
    assert RunStore(path).evaluations(run)[2].held == {"loss": False} and RunStore(path).run(run).best_objective == 1.0
    columns = [row[1] for row in sqlite3.connect(path).execute("PRAGMA table_info(evaluations)")]
    assert columns[-1] == "constraints"
