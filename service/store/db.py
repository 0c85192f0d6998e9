"""The run store: one SQLite file with a rollback journal, written by the daemon, read by `heron runs`.

Everything is committed as it happens (snapshot before the first write, each write before it reaches
the machine, each evaluation before the next write), so a kill -9 loses at most the step under way.
Not WAL: its index is a memory-mapped `-shm` file, and one truncated or made unwritable under the
daemon raised SIGBUS and killed it before any restore; a rollback journal fails as an I/O error, which
the run survives. `heron runs` still reads while the daemon writes, waiting out a commit at most.
The file is checked before every commit to be the one opened: one removed or replaced under the
daemon (SQLite would go on writing into the unlinked inode) is a store failure like a full disk.

Each run also records whether the machine is back where the run found it (`restore`): 'pending' from
its first write until its end action, 'done' after it, 'failed' if a restore gave up, 'superseded'
once an operator started something else. A run left 'pending' or 'failed' (the daemon died, or the
restore never succeeded) is reported at the next start until an operator acts.

Writes that could not be journaled while the store was unwritable (a restore never waits for the
store) are kept in a JSON-lines file beside it and moved into the store when it opens again.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from models.errors import HeronError
from service.machine.guard import WriteRecord

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id TEXT PRIMARY KEY, config_name TEXT NOT NULL, config_yaml TEXT NOT NULL,
    started REAL NOT NULL, ended REAL, status TEXT NOT NULL, message TEXT NOT NULL DEFAULT '',
    dry_run INTEGER NOT NULL DEFAULT 0, direction TEXT NOT NULL DEFAULT 'minimize', restore TEXT
);
CREATE TABLE IF NOT EXISTS snapshot (
    run_id TEXT NOT NULL REFERENCES runs(id), pv TEXT NOT NULL, value REAL NOT NULL, PRIMARY KEY (run_id, pv)
);
CREATE TABLE IF NOT EXISTS writes (
    id INTEGER PRIMARY KEY AUTOINCREMENT, run_id TEXT NOT NULL REFERENCES runs(id), t REAL NOT NULL,
    pv TEXT NOT NULL, old REAL, new REAL NOT NULL, reason TEXT NOT NULL, dry_run INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS evaluations (
    run_id TEXT NOT NULL REFERENCES runs(id), idx INTEGER NOT NULL, step INTEGER NOT NULL, kind TEXT NOT NULL,
    t REAL NOT NULL, x TEXT NOT NULL, readbacks TEXT NOT NULL, channel_values TEXT NOT NULL, objective REAL,
    severity TEXT NOT NULL, flags TEXT NOT NULL, observed INTEGER NOT NULL, prior_prediction REAL,
    prior_w REAL, prior_r REAL, prior_mae REAL, timings TEXT NOT NULL, constraints TEXT NOT NULL DEFAULT '{}',
    PRIMARY KEY (run_id, idx)
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT, run_id TEXT NOT NULL REFERENCES runs(id), t REAL NOT NULL,
    kind TEXT NOT NULL, message TEXT NOT NULL, n_evaluations INTEGER NOT NULL
);
"""
PRIOR_QUALITY = ("prior_w", "prior_r", "prior_mae")  # stored per constraint model beside its value
_EVALUATION_COLUMNS = (
    "run_id, idx, step, kind, t, x, readbacks, channel_values, objective, severity, flags, observed, prior_prediction,"
    " prior_w, prior_r, prior_mae, timings, constraints"
)

# An event's n_evaluations: how many evaluations the run had stored when it happened.
_EVENT = (
    "INSERT INTO events (run_id, t, kind, message, n_evaluations)"
    " VALUES (?1, ?2, ?3, ?4, (SELECT COUNT(*) FROM evaluations WHERE run_id = ?1))"
)


@dataclass
class Evaluation:
    """One evaluation of a run as stored: the point written, what was measured, the prior's quality, timings."""

    idx: int
    step: int  # optimization step; 0 for initial points
    kind: str  # "initial" | "step"
    x: dict[str, float]  # the variables as written (setpoints)
    objective: float | None
    observed: bool  # fed to the engine (False in dry run)
    readbacks: dict[str, float] = field(default_factory=dict)
    channel_values: dict[str, float] = field(default_factory=dict)  # objective and abort channels, shot means
    severity: dict[str, int] = field(default_factory=dict)
    flags: list[str] = field(default_factory=list)
    prior_prediction: float | None = None
    prior_w: float | None = None
    prior_r: float | None = None
    prior_mae: float | None = None
    # seconds: suggest, write, settle, measure, store, observe, total
    timings: dict[str, float] = field(default_factory=dict)
    t: float = field(default_factory=time.time)
    constraints: dict[str, float | None] = field(default_factory=dict)  # name → measured value (None: not finite)
    held: dict[str, bool] = field(default_factory=dict)  # name → whether its bound held
    # name → its model's prior quality after this evaluation: {"prior_w", "prior_r", "prior_mae"} (None: undefined)
    constraint_priors: dict[str, dict[str, float | None]] = field(default_factory=dict)

    @property
    def feasible(self) -> bool:
        """Every constraint held (true without constraints)."""
        return all(self.held.values())


@dataclass(frozen=True)
class Event:
    """A change of a run's status: started, running (resumed), done, stopped, aborted, fault, restored, interrupted."""

    t: float
    kind: str
    message: str
    n_evaluations: int


@dataclass(frozen=True)
class RunRecord:
    """A stored run, with its count of evaluations and its best feasible observed objective (None: none yet)."""

    id: str
    config_name: str
    config_yaml: str
    started: float
    ended: float | None
    status: str
    message: str
    dry_run: bool
    direction: str
    n_evaluations: int
    best_objective: float | None


def _finite(v: float | None) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


class StoreError(HeronError):
    """The run store cannot be used: it was replaced, or SQLite refused it."""


class StoreReplaced(StoreError, sqlite3.OperationalError):
    """The store's file is not the one the store opened: removed, or another put in its place."""


class RunStore:
    """The run store (see the module docstring): one SQLite connection, which threads share under a lock."""

    def __init__(self, path: str | os.PathLike, read_only: bool = False):
        """The store at `path`, created if missing; `read_only`: opened for reading only (a viewer beside
        the daemon), never created, migrated or written."""
        self.path = Path(path)
        self._lock = threading.Lock()
        if read_only:
            if not self.path.is_file():
                raise FileNotFoundError(f"no run store {self.path}")
            uri = f"{self.path.resolve().as_uri()}?mode=ro"
            self._db = sqlite3.connect(uri, uri=True, check_same_thread=False, isolation_level=None)
            self._db.execute("PRAGMA busy_timeout=5000")  # the daemon may be writing
            self._identity = self._file_identity()
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        with self._lock:
            self._db.execute("PRAGMA journal_mode=DELETE")  # also turns a store written in WAL mode back
            self._db.execute("PRAGMA synchronous=FULL")  # a rollback journal needs it to survive a power cut
            self._db.execute("PRAGMA busy_timeout=5000")
            self._db.executescript(_SCHEMA)
            columns = {row[1] for row in self._db.execute("PRAGMA table_info(runs)")}
            if "restore" not in columns:  # a store written before restore outcomes were kept
                self._db.execute("ALTER TABLE runs ADD COLUMN restore TEXT")
            columns = {row[1] for row in self._db.execute("PRAGMA table_info(evaluations)")}
            if "constraints" not in columns:  # a store written before constraints: its runs had none
                self._db.execute("ALTER TABLE evaluations ADD COLUMN constraints TEXT NOT NULL DEFAULT '{}'")
        self._identity = self._file_identity()

    def _file_identity(self) -> tuple[int, int] | None:
        try:
            st = os.stat(self.path)
        except FileNotFoundError:
            return None
        return st.st_dev, st.st_ino

    def close(self) -> None:
        """Close the connection (the file stays)."""
        self._db.close()

    @property
    def fallback_path(self) -> Path:
        """Where writes go that the store could not take (see the module doc)."""
        return self.path.with_name(self.path.name + ".unjournaled.jsonl")

    def _tx(self, sql: str, rows: Iterable[tuple] | tuple = (), *more: tuple[str, tuple]) -> None:
        """One transaction: `sql` with `rows` (one tuple, or many), then each (sql, params) of `more`."""
        with self._lock:
            if self._file_identity() != self._identity:
                raise StoreReplaced(f"the store file {self.path} was removed or replaced under the daemon")
            self._db.execute("BEGIN IMMEDIATE")
            try:
                if isinstance(rows, tuple):
                    self._db.execute(sql, rows)
                else:
                    self._db.executemany(sql, rows)
                for statement, params in more:
                    self._db.execute(statement, params)
                self._db.execute("COMMIT")
            except BaseException:
                # SQLite may have rolled back by itself (a full disk): a second ROLLBACK would raise and hide
                # the real error
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                raise

    # --- written by the daemon ---------------------------------------------------------------

    def create_run(
        self,
        config_name: str,
        config_yaml: str,
        direction: str = "minimize",
        dry_run: bool = False,
        message: str = "",
    ) -> str:
        """A new run, status 'running' (and, unless a dry run, its restore 'pending'); returns its id."""
        run_id = time.strftime("%Y%m%d-%H%M%S", time.gmtime()) + "-" + uuid.uuid4().hex[:6]
        now = time.time()
        self._tx(
            "INSERT INTO runs (id, config_name, config_yaml, started, status, message, dry_run, direction)"
            " VALUES (?,?,?,?,?,?,?,?)",
            (run_id, config_name, config_yaml, now, "running", message, int(dry_run), direction),
            (_EVENT, (run_id, now, "started", message)),
        )
        if not dry_run:
            self.set_restore(run_id, "pending")
        return run_id

    def save_snapshot(self, run_id: str, values: Mapping[str, float]) -> None:
        """The setpoints as the run found them: what a restore writes back."""
        self._tx(
            "INSERT INTO snapshot (run_id, pv, value) VALUES (?,?,?)",
            [(run_id, pv, float(v)) for pv, v in values.items()],
        )

    def log_writes(self, run_id: str, records: Iterable[WriteRecord]) -> None:
        """Machine writes (old value, new value, reason), before they reach the machine."""
        self._tx(
            "INSERT INTO writes (run_id, t, pv, old, new, reason, dry_run) VALUES (?,?,?,?,?,?,?)",
            [(run_id, r.timestamp, r.pv, _finite(r.old), r.new, r.reason, int(r.dry_run)) for r in records],
        )

    def add_evaluation(self, run_id: str, e: Evaluation) -> None:
        """One evaluation, whole (NaN kept as NULL)."""
        self._tx(
            f"INSERT INTO evaluations ({_EVALUATION_COLUMNS}) VALUES ({', '.join('?' * 18)})",
            (
                run_id,
                e.idx,
                e.step,
                e.kind,
                e.t,
                json.dumps(e.x),
                json.dumps(e.readbacks),
                json.dumps(e.channel_values),
                _finite(e.objective),
                json.dumps(e.severity),
                json.dumps(e.flags),
                int(e.observed),
                _finite(e.prior_prediction),
                _finite(e.prior_w),
                _finite(e.prior_r),
                _finite(e.prior_mae),
                json.dumps(e.timings),
                json.dumps({n: {"value": _finite(v), "held": bool(e.held.get(n)),
                                **{k: _finite(q) for k, q in e.constraint_priors.get(n, {}).items()}}
                            for n, v in e.constraints.items()}),
            ),
        )

    def update_timings(self, run_id: str, idx: int, timings: Mapping[str, float]) -> None:
        """An evaluation's timings, once the step that made it has ended."""
        self._tx(
            "UPDATE evaluations SET timings = ? WHERE run_id = ? AND idx = ?", (json.dumps(dict(timings)), run_id, idx)
        )

    def set_status(self, run_id: str, status: str, message: str = "", ended: bool = False) -> None:
        """The run's status and message now; each change is kept as an event too."""
        now = time.time()
        self._tx(
            "UPDATE runs SET status = ?, message = ?, ended = COALESCE(?, ended) WHERE id = ?",
            (status, message, now if ended else None, run_id),
            (_EVENT, (run_id, now, status, message)),
        )

    def set_restore(self, run_id: str, state: str) -> None:
        """'pending' | 'done' | 'failed' | 'superseded' (see the module doc)."""
        self._tx("UPDATE runs SET restore = ? WHERE id = ?", (state, run_id))

    def supersede(self, except_run: str) -> None:
        """An operator acted (started `except_run`, or restored it): other runs' unfinished restores are
        no longer reported."""
        self._tx(
            "UPDATE runs SET restore = 'superseded' WHERE restore IN ('pending', 'failed') AND id != ?", (except_run,)
        )

    def unrestored(self) -> list[str]:
        """Runs that may have left the machine away from their snapshot, oldest first."""
        with self._lock:
            rows = self._db.execute(
                "SELECT id FROM runs WHERE restore IN ('pending', 'failed') ORDER BY started"
            ).fetchall()
        return [r[0] for r in rows]

    def mark_interrupted(self) -> list[str]:
        """Runs left 'running' by a daemon that died; called at start-up. Returns their ids."""
        with self._lock:
            ids = [r[0] for r in self._db.execute("SELECT id FROM runs WHERE status = 'running'")]
        for run_id in ids:
            self.set_status(run_id, "interrupted", "the daemon stopped during this run; RESUME or RESTORE it")
        return ids

    def keep_for_later(self, run_id: str, writes: Iterable[WriteRecord] = (), outcome: Mapping[str, Any] | None = None
                       ) -> None:
        """Append what the store could not take (writes, or a run's outcome: status, message, restore) to the
        fallback file; `recover_for_later` moves it in. Best effort: the log has it too."""
        lines = [{"run_id": run_id, "write": asdict(r)} for r in writes]
        if outcome is not None:
            lines.append({"run_id": run_id, "outcome": dict(outcome)})
        with open(self.fallback_path, "a") as out:
            out.writelines(json.dumps(line) + "\n" for line in lines)
            out.flush()
            os.fsync(out.fileno())

    def recover_for_later(self) -> int:
        """Move the fallback file's lines into the store, in order; returns how many."""
        if not self.fallback_path.exists():
            return 0
        lines = [json.loads(line) for line in self.fallback_path.read_text().splitlines() if line.strip()]
        for line in lines:
            if "write" in line:
                self.log_writes(line["run_id"], [WriteRecord(**line["write"])])
            else:
                o = line["outcome"]
                self.set_status(line["run_id"], o["status"], o["message"], ended=True)
                if o.get("restore"):
                    self.set_restore(line["run_id"], o["restore"])
        self.fallback_path.unlink()
        return len(lines)

    # --- read by anyone ----------------------------------------------------------------------

    # Each run with its evaluation count and its best observed objective among the feasible evaluations
    # (every constraint held), in one query: a store of a thousand runs is listed in milliseconds.
    _RUNS = (
        "SELECT r.id, r.config_name, r.config_yaml, r.started, r.ended, r.status, r.message, r.dry_run, r.direction,"
        " (SELECT COUNT(*) FROM evaluations e WHERE e.run_id = r.id),"
        " (SELECT CASE r.direction WHEN 'maximize' THEN MAX(e.objective) ELSE MIN(e.objective) END"
        "  FROM evaluations e WHERE e.run_id = r.id AND e.observed = 1 AND e.objective IS NOT NULL"
        "  AND NOT EXISTS (SELECT 1 FROM json_each(e.constraints) c WHERE json_extract(c.value, '$.held') = 0))"
        " FROM runs r"
    )

    def runs(self) -> list[RunRecord]:
        """Every run, oldest first."""
        return self._records(" ORDER BY r.started")

    def _records(self, where: str, params: tuple = ()) -> list[RunRecord]:
        with self._lock:
            rows = self._db.execute(self._RUNS + where, params).fetchall()
        return [RunRecord(rid, name, text, started, ended, status, msg, bool(dry), direction, n, best)
                for rid, name, text, started, ended, status, msg, dry, direction, n, best in rows]

    def run(self, run_id: str | None = None) -> RunRecord:
        """A run by id, or by unique id prefix; None: the latest."""
        if run_id is None:
            latest = self._records(" ORDER BY r.started DESC, r.rowid DESC LIMIT 1")
            if not latest:
                raise KeyError("the store holds no runs")
            return latest[0]
        hits = self._records(" WHERE substr(r.id, 1, ?) = ? ORDER BY r.started", (len(run_id), run_id))
        if len(hits) != 1:
            if not hits and not self._records(" LIMIT 1"):
                raise KeyError("the store holds no runs")
            raise KeyError(f"no run {run_id!r}" if not hits else f"{run_id!r} matches {len(hits)} runs")
        return hits[0]

    def snapshot(self, run_id: str) -> dict[str, float]:
        """The run's snapshot: PV → value as found."""
        with self._lock:
            return dict(self._db.execute("SELECT pv, value FROM snapshot WHERE run_id = ?", (run_id,)).fetchall())

    def writes(self, run_id: str) -> list[WriteRecord]:
        """The run's machine writes, in the order made."""
        with self._lock:
            rows = self._db.execute(
                "SELECT pv, old, new, reason, dry_run, t FROM writes WHERE run_id = ? ORDER BY id", (run_id,)
            ).fetchall()
        return [
            WriteRecord(pv, math.nan if old is None else old, new, reason, bool(dry), t)
            for pv, old, new, reason, dry, t in rows
        ]

    def events(self, run_id: str) -> list[Event]:
        """The run's status changes, oldest first (none for runs stored before events were kept)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT t, kind, message, n_evaluations FROM events WHERE run_id = ? ORDER BY id", (run_id,)
            ).fetchall()
        return [Event(*row) for row in rows]

    def evaluations(self, run_id: str) -> list[Evaluation]:
        """The run's evaluations, in order."""
        with self._lock:
            rows = self._db.execute(
                "SELECT idx, step, kind, x, objective, observed, readbacks, channel_values, severity, flags,"
                " prior_prediction, prior_w, prior_r, prior_mae, timings, t, constraints"
                " FROM evaluations WHERE run_id = ? ORDER BY idx",
                (run_id,),
            ).fetchall()
        return [
            Evaluation(
                idx=r[0],
                step=r[1],
                kind=r[2],
                x=json.loads(r[3]),
                objective=r[4],
                observed=bool(r[5]),
                readbacks=json.loads(r[6]),
                channel_values=json.loads(r[7]),
                severity=json.loads(r[8]),
                flags=json.loads(r[9]),
                prior_prediction=r[10],
                prior_w=r[11],
                prior_r=r[12],
                prior_mae=r[13],
                timings=json.loads(r[14]),
                t=r[15],
                **_constraint_fields(json.loads(r[16])),
            )
            for r in rows
        ]


def _constraint_fields(stored: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """An evaluation's constraints column → its constraints, held and constraint_priors fields."""
    return {
        "constraints": {n: c["value"] for n, c in stored.items()},
        "held": {n: c["held"] for n, c in stored.items()},
        "constraint_priors": {n: {k: c[k] for k in PRIOR_QUALITY if k in c} for n, c in stored.items()
                              if any(k in c for k in PRIOR_QUALITY)},
    }


def evaluation_rows(evaluations: Iterable[Evaluation]) -> list[dict[str, object]]:
    """Flat rows for export: one column per variable, readback, channel and timing."""
    rows = []
    for e in evaluations:
        d = asdict(e)
        row: dict[str, object] = {
            k: d[k]
            for k in (
                "idx",
                "step",
                "kind",
                "t",
                "objective",
                "observed",
                "prior_prediction",
                "prior_w",
                "prior_r",
                "prior_mae",
            )
        }
        row.update({f"x:{k}": v for k, v in e.x.items()})
        row.update({f"rb:{k}": v for k, v in e.readbacks.items()})
        row.update({f"ch:{k}": v for k, v in e.channel_values.items()})
        row.update({f"sev:{k}": v for k, v in e.severity.items()})
        row.update({f"time:{k}": v for k, v in e.timings.items()})
        row.update({f"con:{k}": v for k, v in e.constraints.items()})
        row.update({f"held:{k}": v for k, v in e.held.items()})
        row.update({f"con_{q}:{k}": v.get(q) for k, v in e.constraint_priors.items() for q in PRIOR_QUALITY})
        if e.held:
            row["feasible"] = e.feasible
        row["flags"] = "; ".join(e.flags)
        rows.append(row)
    return rows


def xopt_columns(config: Mapping[str, Any]) -> list[tuple[str, str, str]]:
    """(column, source, key) for Xopt's data, named as in the VOCS that `heron config export` writes: each
    variable (source "x"), the objective ("objective"), each constraint ("constraint": its measured value)
    and each of the objective's PVs (the VOCS's observables), read from the measured channels ("pv")."""
    variables = [v["name"] for v in config["variables"]]
    objective = config["objective"].get("name", "objective")
    constraints = [c["name"] for c in config.get("constraints", [])]
    taken = {*variables, objective, *constraints}
    observables = [pv for pv in dict.fromkeys(config["objective"]["pvs"].values()) if pv not in taken]
    return ([(n, "x", n) for n in variables] + [(objective, "objective", "")]
            + [(name, "constraint", name) for name in constraints] + [(pv, "pv", pv) for pv in observables])


def xopt_rows(evaluations: Iterable[Evaluation], config: Mapping[str, Any]) -> list[dict[str, float | None]]:
    """Rows Xopt takes as data (`X.add_data(pd.read_csv(f))`), columns as `xopt_columns`. Only the
    evaluations the engine learned from: a dry run's measurements are not taken at the proposed x."""
    columns = xopt_columns(config)

    def value(e: Evaluation, source: str, key: str) -> float | None:
        if source == "constraint":  # a store from before constraints: the PV of a single-PV constraint
            return e.constraints.get(key, e.channel_values.get(pvs.get(key, "")))
        return e.x.get(key) if source == "x" else e.objective if source == "objective" else e.channel_values.get(key)

    pvs = {c["name"]: c.get("pv") or "" for c in config.get("constraints", [])}

    return [{col: value(e, source, key) for col, source, key in columns}
            for e in evaluations if e.observed and e.objective is not None]


def overhead_s(e: Evaluation) -> float | None:
    """Seconds of a step beyond settling and engine compute: writes, reads, the store, bookkeeping."""
    t = e.timings
    if "total" not in t:
        return None
    return t["total"] - t.get("settle", 0.0) - t.get("suggest", 0.0) - t.get("observe", 0.0)
