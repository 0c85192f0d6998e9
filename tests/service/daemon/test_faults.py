"""The fault matrix: the simulated IOC and the daemon as separate processes over CA, one test per
way a run can go wrong. Each checks that the machine ends at the snapshot (or the stated end action), that
MSG names the cause, and that no committed evaluation is lost."""

from __future__ import annotations

import json
import os
import resource
import signal
import sqlite3
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import epics
import pytest
import yaml
from ca_helpers import ServerProcess

from service.store import RunStore
from tests.service.daemon.conftest import (
    OPERATOR,
    PREFIX,
    QUADS,
    SMALL,
    command,
    get,
    msg,
    setpoints,
    state,
    wait_state,
)

pytestmark = pytest.mark.timeout(240)

QE01 = QUADS[2]  # QUAD:IN20:425:BCTRL, the operator leaves it at -1.9


def config(configs: Path, file: str, **changes) -> str:
    data = {**SMALL, **changes}
    (configs / f"{file}.yaml").write_text(yaml.safe_dump(data))
    return file


def with_variable(name: str, **changes) -> list[dict]:
    return [{**v, **changes} if v["name"] == name else v for v in SMALL["variables"]]


def start(name: str, store_path: Path, prefix: str = PREFIX) -> str:
    store = RunStore(store_path)
    before = {r.id for r in store.runs()}
    seq = epics.caget(prefix + "CMD_SEQ", use_monitor=False, timeout=5)
    assert epics.caput(prefix + "CONFIG", name, wait=True, timeout=5) == 1
    assert epics.caput(prefix + "CMD", "START", wait=True, timeout=60) == 1
    assert epics.caget(prefix + "CMD_SEQ", use_monitor=False, timeout=5) == seq + 1, msg()
    new = [r.id for r in store.runs() if r.id not in before]
    store.close()
    assert len(new) == 1, new
    return new[0]


def wait_evaluations(store_path: Path, run_id: str, n: int, timeout: float = 60.0) -> None:
    store = RunStore(store_path)
    t0 = time.monotonic()
    try:
        while store.run(run_id).n_evaluations < n:
            assert time.monotonic() - t0 < timeout, f"fewer than {n} evaluations after {timeout} s: {msg()}"
            time.sleep(0.05)
    finally:
        store.close()


def wait_msg(text: str, timeout: float = 60.0, prefix: str = PREFIX) -> str:
    t0 = time.monotonic()
    read = lambda: epics.caget(prefix + "MSG.VAL$", as_string=True, count=256, use_monitor=False, timeout=5)  # noqa: E731
    while text not in (now := read()):
        assert time.monotonic() - t0 < timeout, f"MSG never said {text!r}: {now!r}"
        time.sleep(0.05)
    return now


# --- 1. a full disk under the store -----------------------------------------------------------------


@contextmanager
def own_daemon(ca_ports, folder: Path, prefix: str):
    """A daemon of this module's own (its store in `folder`), on the auxiliary daemon port."""
    argv = [sys.executable, "-m", "service.cli", "--log-json", "serve", "--prefix", prefix,
            "--configs", str(folder / "configs"), "--store", str(folder / "runs.sqlite")]
    with ServerProcess(argv, ca_ports.server_env(ca_ports.daemon_aux), ready_pv=prefix + "HEARTBEAT") as server:
        yield server


@contextmanager
def own_run(ca_ports, folder: Path, steps: int):
    """A run of `steps` steps on a daemon of this module's own, 3 evaluations in: (daemon, store path, run id)."""
    (folder / "configs").mkdir()
    config(folder / "configs", "own", steps=steps)
    store_path = folder / "runs.sqlite"
    with own_daemon(ca_ports, folder, "HF:") as daemon:
        run_id = start("own", store_path, prefix="HF:")
        wait_evaluations(store_path, run_id, 3)
        yield daemon, store_path, run_id


def test_a_store_that_fills_up_mid_run_restores_first_and_names_the_real_error(machine, ca_ports, tmp_path):
    with own_run(ca_ports, tmp_path, steps=200) as (daemon, store_path, run_id):
        # no file the daemon writes may grow any more: the store's next commit fails as on a full disk
        limit = max(p.stat().st_size for p in tmp_path.glob("runs.sqlite*"))
        resource.prlimit(daemon.process.pid, resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
        assert wait_state({"FAULT"}, prefix="HF:") == "FAULT"
        text = wait_msg("snapshot restored", prefix="HF:")
        assert "disk I/O error" in text and "rollback" not in text, text
        assert setpoints() == OPERATOR
        committed = RunStore(store_path).evaluations(run_id)
        assert len(committed) >= 3
        resource.prlimit(daemon.process.pid, resource.RLIMIT_FSIZE, (resource.RLIM_INFINITY,) * 2)
    # the next start takes in what the store could not: the restore's writes and the run's outcome
    with own_daemon(ca_ports, tmp_path, "HF:"):
        store = RunStore(store_path)
        restores = [w for w in store.writes(run_id) if "restore" in w.reason]
        assert restores and restores[-1].new == OPERATOR[restores[-1].pv]
        assert store.run(run_id).status == "fault" and store.unrestored() == []
        assert [e.idx for e in store.evaluations(run_id)] == [e.idx for e in committed]


def test_a_store_deleted_mid_run_is_a_store_failure_the_run_faults_restores_and_keeps_the_journal(
    machine, ca_ports, tmp_path
):
    with own_run(ca_ports, tmp_path, steps=200) as (_, store_path, run_id):
        for file in tmp_path.glob("runs.sqlite*"):
            file.unlink()  # SQLite would go on writing into the unlinked file: the run's data then goes nowhere
        assert wait_state({"FAULT"}, prefix="HF:") == "FAULT"
        text = wait_msg("snapshot restored", prefix="HF:")
        assert "removed or replaced" in text, text
        assert setpoints() == OPERATOR
    # the restore's writes were kept beside the store, and the next start takes them in
    kept = [json.loads(line) for line in (tmp_path / "runs.sqlite.unjournaled.jsonl").read_text().splitlines()]
    assert any("restore" in line.get("write", {}).get("reason", "") for line in kept), kept
    with own_daemon(ca_ports, tmp_path, "HF:"):
        restores = [w for w in RunStore(store_path).writes(run_id) if "restore" in w.reason]
        assert restores and restores[-1].new == OPERATOR[restores[-1].pv]


def test_a_store_side_file_made_unwritable_cannot_take_the_daemon_down(machine, ca_ports, tmp_path):
    # a WAL store maps its -shm index into memory: truncated (or made immutable) under the daemon, the next
    # access was a SIGBUS that killed it before any restore; the store keeps no memory-mapped file now
    with own_run(ca_ports, tmp_path, steps=8) as (daemon, store_path, run_id):
        shm = store_path.with_name("runs.sqlite-shm")
        mapped = shm.exists()
        if mapped:
            os.truncate(shm, 0)
        assert wait_state({"DONE", "FAULT"}, prefix="HF:") == "DONE", msg("HF:")
        assert daemon.process.poll() is None and not mapped
        assert setpoints() == OPERATOR
        assert RunStore(store_path).run(run_id).n_evaluations >= 8


# --- 2. and 3. ABORT acts at once, whatever the run is doing -------------------------------------------


def aborted(store_path: Path, run_id: str) -> tuple[float, float, list]:
    """ABORT now; returns when it was sent, when the daemon had taken it (its put completed: the flag is
    set by then) and, once restored, every write made since it was sent."""
    t_abort = time.time()
    assert command("ABORT") == 1
    t_taken = time.time()
    assert wait_state({"IDLE", "FAULT"}) == "IDLE", msg()
    time.sleep(0.5)  # the journal's queued writes
    return t_abort, t_taken, [w for w in RunStore(store_path).writes(run_id) if w.timestamp >= t_abort]


@pytest.mark.parametrize("delay", [0.3, 1.1, 2.4])
def test_abort_writes_nothing_but_the_restore_and_starts_it_within_a_second(machine, configs, store_path, delay):
    machine.set_slew(0.3)  # moves take seconds: an abort meets settles as well as suggest() and measurements
    run_id = start(config(configs, "slow", steps=200), store_path)
    wait_evaluations(store_path, run_id, 1)
    time.sleep(delay)
    t_abort, t_taken, after = aborted(store_path, run_id)
    # a write of the run's may still go out while the command is on its way (seen under load)
    taken = [w for w in after if w.timestamp >= t_taken]
    assert all("restore" in w.reason for w in taken), [w.reason for w in taken]
    restores = [w for w in after if "restore" in w.reason]
    assert restores and restores[0].timestamp - t_abort < 1.0
    assert setpoints() == OPERATOR and "snapshot restored" in msg()


@pytest.mark.parametrize("wait", ["settle", "shots"])
def test_abort_cuts_short_the_settle_delay_and_the_wait_between_shots(machine, configs, store_path, wait):
    changes = ({"settle": {**SMALL["settle"], "delay": 20.0}} if wait == "settle"
               else {"objective": {**SMALL["objective"], "shots": 3, "shot_interval": 20.0}})
    run_id = start(config(configs, f"waits_{wait}", steps=200, **changes), store_path)
    time.sleep(1.5)  # inside the first initial point's 20 s wait
    assert RunStore(store_path).run(run_id).n_evaluations == 0
    t_abort, _, after = aborted(store_path, run_id)
    assert after and after[0].timestamp - t_abort < 1.0, [(w.reason, w.timestamp - t_abort) for w in after]
    assert setpoints() == OPERATOR and "snapshot restored" in msg()


def test_abort_while_the_store_is_stalled_restores_at_once(machine, configs, store_path):
    run_id = start(config(configs, "long", steps=200), store_path)
    wait_evaluations(store_path, run_id, 2)
    lock = sqlite3.connect(store_path, isolation_level=None)
    lock.execute("BEGIN EXCLUSIVE")  # every write of the daemon's now waits (its busy timeout is 5 s)
    try:
        time.sleep(0.5)
        t0 = time.monotonic()
        assert command("ABORT") == 1
        while setpoints() != OPERATOR:
            assert time.monotonic() - t0 < 3.0, "the restore waited for the store"
            time.sleep(0.02)
    finally:
        lock.execute("ROLLBACK")
        lock.close()
    assert wait_state({"IDLE", "FAULT"}) == "IDLE" and "snapshot restored" in msg(), msg()


# --- 4. an expression that would freeze the daemon ----------------------------------------------------


@pytest.mark.parametrize("expression", ["sx + 10**10**10", "-" * 30000 + "sx", "sx+" * 5000 + "sy", "min(sx)"])
def test_a_runaway_expression_is_refused_at_start_and_the_pvs_keep_answering(machine, configs, expression):
    name = config(configs, "runaway", objective={**SMALL["objective"], "expression": expression})
    beat = get("HEARTBEAT")
    t0 = time.monotonic()
    assert command("START", name) == 0
    assert time.monotonic() - t0 < 5.0
    assert "START refused" in msg() and "objective" in get("LAST_REFUSAL.VAL$", as_string=True, count=256)
    time.sleep(1.5)
    assert get("HEARTBEAT") > beat and setpoints() == OPERATOR


# --- 5. RESUME obeys a config tightened since -----------------------------------------------------------


def test_resume_obeys_the_config_file_it_started_from_as_tightened_since(machine, configs, store_path):
    # the config's own name differs from its file's, as in every file `heron config import --out` writes
    name = config(configs, "resumable", name="my-routine", steps=200, initial={"kind": "current"})
    run_id = start(name, store_path)
    wait_evaluations(store_path, run_id, 3)
    aborted(store_path, run_id)
    config(configs, name, name="my-routine", steps=200, initial={"kind": "current"},
           variables=with_variable(QE01, low=-2.6, high=-2.4, max_travel=0.05))
    n_writes = len(RunStore(store_path).writes(run_id))
    epics.caput(PREFIX + "TARGET_RUN", run_id, wait=True)
    assert command("RESUME") == 1, msg()
    wait_evaluations(store_path, run_id, RunStore(store_path).run(run_id).n_evaluations + 3)
    aborted(store_path, run_id)
    resumed = [w for w in RunStore(store_path).writes(run_id)[n_writes:] if w.pv == QE01]
    steps = [w for w in resumed if "restore" not in w.reason]
    assert steps and all(abs(w.new - w.old) <= 0.05 + 1e-12 for w in resumed)
    assert all(-2.6 <= w.new <= -2.4 for w in steps if "ramp" not in w.reason)
    assert setpoints() == OPERATOR
    (configs / f"{name}.yaml").unlink()  # the file it started from is gone: nothing says what may be tuned now
    assert command("RESUME") == 0 and "resumable" in msg() and "gone" in msg(), msg()


# --- 6. and 7. a restore from outside the box, and a crash during one ------------------------------------


def test_a_fault_restore_ramps_back_from_outside_the_box(machine, ioc, configs, store_path):
    # the operator's QE01 (-1.9) lies outside this box; a restarted IOC comes back at -1.0808, further out
    outside = config(configs, "outside", steps=200, initial={"kind": "current"},
                     variables=with_variable(QE01, low=-3.5, high=-2.0))
    run_id = start(outside, store_path)
    wait_evaluations(store_path, run_id, 3)
    ioc.process.kill()
    ioc.process.wait()
    assert wait_state({"RESTORING"}) == "RESTORING"  # retrying against the dead IOC
    ioc.start()
    assert wait_state({"FAULT"}) == "FAULT"
    text = wait_msg("snapshot restored")
    assert "NOT" not in text and setpoints() == OPERATOR


def test_a_crash_during_a_fault_restore_is_reported_until_an_operator_acts(machine, ioc, daemon, configs, store_path):
    run_id = start(config(configs, "long", steps=200), store_path)
    wait_evaluations(store_path, run_id, 3)
    ioc.process.kill()
    ioc.process.wait()
    assert wait_state({"RESTORING"}) == "RESTORING"
    time.sleep(1.5)  # the daemon is retrying its restore against a machine that does not answer
    daemon.process.kill()
    daemon.process.wait()
    ioc.start()
    daemon.start()
    assert state() == "IDLE" and run_id in msg() and "RESTORE" in msg()
    unrestored = epics.PV(PREFIX + "UNRESTORED").get_with_metadata(form="time", as_string=True, use_monitor=False)
    assert unrestored["value"] == run_id and unrestored["severity"] == 1  # MINOR until an operator acts
    epics.caput(PREFIX + "TARGET_RUN", run_id, wait=True)
    assert command("RESTORE") == 1
    assert wait_state({"IDLE", "FAULT"}) == "IDLE" and setpoints() == OPERATOR
    time.sleep(0.3)
    assert get("UNRESTORED", as_string=True) == "" and RunStore(store_path).unrestored() == []


# --- 8. a setpoint the IOC will not let anyone write ----------------------------------------------------


def test_a_read_only_setpoint_refuses_the_start_before_any_write(machine, configs, store_path):
    laser = {"name": "CAMR:IN20:186:R_DIST", "readback": "CAMR:IN20:186:R_DIST", "low": 300.0, "high": 450.0}
    name = config(configs, "readonly", variables=[*SMALL["variables"], laser],
                  initial={"kind": "current"})
    n_runs = len(RunStore(store_path).runs())
    assert command("START", name) == 0
    assert "no write access to CAMR:IN20:186:R_DIST" in get("LAST_REFUSAL.VAL$", as_string=True, count=256)
    assert len(RunStore(store_path).runs()) == n_runs and setpoints() == OPERATOR


# --- 9. refusals always say why, and CMD_SEQ counts only accepted commands ------------------------------


@pytest.mark.parametrize("value", [6, 7, 99, 65535])
def test_a_cmd_value_that_is_no_command_is_refused_with_a_reason(machine, value):
    seq = get("CMD_SEQ")
    epics.caput(PREFIX + "CMD", value, wait=True, timeout=5)
    assert get("CMD_SEQ") == seq
    refusal = get("LAST_REFUSAL.VAL$", as_string=True, count=256)
    assert "CMD refused" in refusal and "CMD refused" in msg()
    assert "one of NONE, START, STOP, ABORT, RESUME, RESTORE" in refusal, refusal  # the reason, not only a type


def test_a_refused_put_with_callback_is_answered_at_once(machine):
    # the put's own reply with the failure status, not a bare error message beside it
    from caproto.sync.client import write

    t0 = time.monotonic()
    reply = write(PREFIX + "CMD", [99], notify=True, timeout=5)
    assert time.monotonic() - t0 < 1.0 and reply.status.name == "ECA_PUTFAIL", reply


def test_config_cannot_change_under_a_run_it_names(machine, configs, store_path):
    run_id = start(config(configs, "long", steps=200), store_path)
    wait_evaluations(store_path, run_id, 1)
    epics.caput(PREFIX + "CONFIG", "other", wait=True, timeout=5)
    assert get("CONFIG", as_string=True) == "long"
    assert "CONFIG refused: it can only change while no run is active" in get("LAST_REFUSAL.VAL$", as_string=True,
                                                                             count=256)
    assert command("ABORT") == 1
    wait_state({"IDLE"})
    epics.caput(PREFIX + "CONFIG", "other", wait=True, timeout=5)
    assert get("CONFIG", as_string=True) == "other"


def test_a_config_file_name_that_is_not_utf8_is_skipped_and_configs_stays_readable(machine, configs):
    config(configs, "readable")
    undecodable = Path(os.fsdecode(bytes(configs) + b"/caf\xe9.yaml"))  # latin-1 é
    undecodable.write_text("steps: 1\n")
    try:
        time.sleep(1.5)  # CONFIGS is refreshed every second
        names = epics.caget(PREFIX + "CONFIGS", use_monitor=False, timeout=5)
        assert "readable" in list(names), names
    finally:
        undecodable.unlink()  # the folder is the session's: the other tests list it


def test_a_refusal_stays_in_last_refusal_while_the_run_goes_on(machine, configs, store_path):
    run_id = start(config(configs, "long", steps=200), store_path)
    assert command("START", "long") == 0
    wait_evaluations(store_path, run_id, 2)
    assert "START refused: busy" in get("LAST_REFUSAL.VAL$", as_string=True, count=256)
    assert "busy" not in msg()  # MSG shows the progress again
    assert command("STOP") == 1 and get("LAST_REFUSAL", as_string=True) == ""
    wait_state({"DONE", "FAULT"})


def test_a_start_refused_while_loading_leaves_cmd_seq_alone_and_names_no_run(machine, configs):
    name = config(configs, "noprior", prior={"model": "no_such_model"})
    assert command("START", name) == 0
    # no run id, not the previous run's: a client reading RUN_ID must not attribute the refusal to it
    assert "no_such_model" in get("LAST_REFUSAL.VAL$", as_string=True, count=256) and get("RUN_ID") == ""


@pytest.mark.parametrize(("field", "changes"), [
    ("initial.n", {"initial": {"kind": "random", "n": 1_000_000_000_000}}),
    ("steps", {"steps": 10**9}),
    ("objective.shots", {"objective": {**SMALL["objective"], "shots": 10**9}}),
])
def test_a_count_without_end_is_refused_by_field_at_once(machine, configs, field, changes):
    t0 = time.monotonic()
    assert command("START", config(configs, "endless", **changes)) == 0
    assert field in get("LAST_REFUSAL.VAL$", as_string=True, count=256) and time.monotonic() - t0 < 5
    assert state() == "IDLE"


def test_nan_and_infinite_bounds_are_refused_by_field(machine, configs):
    for bad in (float("nan"), float("inf")):
        name = config(configs, "nanbound", variables=with_variable(QE01, low=bad))
        assert command("START", name) == 0
        assert "variables.2.low" in get("LAST_REFUSAL.VAL$", as_string=True, count=256)


# --- 10. a start from outside the box ramps in, live and dry ---------------------------------------------


@pytest.mark.parametrize("dry", [True, False])
def test_a_start_from_outside_the_box_ramps_in(machine, configs, store_path, dry):
    # QE01 at -1.9 is 0.8 above this box; max travel 0.1 per write
    name = config(configs, "ramp_in", steps=2, initial={"kind": "current"},
                  variables=with_variable(QE01, low=-3.0, high=-2.7, max_travel=0.1))
    epics.caput(PREFIX + "DRY_RUN", int(dry), wait=True)
    try:
        run_id = start(name, store_path)
        assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
    finally:
        epics.caput(PREFIX + "DRY_RUN", 0, wait=True)
    writes = [w for w in RunStore(store_path).writes(run_id) if w.pv == QE01]
    assert len([w for w in writes if "initial point" in w.reason]) >= 8
    assert all(abs(w.new - w.old) <= 0.1 + 1e-12 and w.dry_run == dry for w in writes)
    assert setpoints() == OPERATOR


# --- 11. the smaller ones -------------------------------------------------------------------------------


def test_a_daemon_started_with_sigint_ignored_still_stops_on_sigint(ca_ports, tmp_path):
    (tmp_path / "configs").mkdir()
    argv = [sys.executable, "-m", "service.cli", "serve", "--prefix", "HS:", "--configs", str(tmp_path / "configs"),
            "--store", str(tmp_path / "runs.sqlite")]

    def ignore_sigint() -> None:  # as a background job of a non-interactive shell starts it
        signal.signal(signal.SIGINT, signal.SIG_IGN)

    server = ServerProcess(argv, ca_ports.server_env(ca_ports.daemon_aux), ready_pv="HS:HEARTBEAT")
    with open(server.log_path, "ab") as out:
        server.process = subprocess.Popen(argv, env=server.env, stdout=out, stderr=subprocess.STDOUT,
                                          preexec_fn=ignore_sigint)
    server.wait_ready()
    server.process.send_signal(signal.SIGINT)
    assert server.process.wait(20) == 0


def test_config_names_are_utf8_end_to_end(machine):
    assert command("START", "größe") == 0
    raw = get("MSG.VAL$", count=256)  # the bytes as served (pyepics itself decodes text as latin-1)
    assert "no run config 'größe'" in bytes(raw.astype("uint8")).rstrip(b"\0").decode("utf-8")


# --- 10. a setpoint changed under the run (an IOC that clamps at a lowered DRVH, as EPICS base does) -------


def watch_states(seconds: float) -> list[str]:
    """STATE, read every 20 ms for `seconds`, each change once."""
    seen: list[str] = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        now = state()
        if not seen or seen[-1] != now:
            seen.append(now)
        if now in ("FAULT", "IDLE", "DONE") and len(seen) > 1:
            break
        time.sleep(0.02)
    return seen


def test_a_setpoint_clamped_mid_run_is_not_observed_and_the_failed_restore_raises_unrestored_at_once(
    machine, configs, store_path
):
    machine.clamp()  # as an EPICS base ao record: a lowered DRVH drags the setpoint down with it at once
    name = config(configs, "clamped", steps=200, restore_timeout=3.0)
    run_id = start(name, store_path)
    wait_evaluations(store_path, run_id, 3)
    assert epics.caput(QE01 + ".DRVH", -3.45, wait=True, timeout=5) == 1
    states = watch_states(30)
    assert states[-1] == "FAULT" and "RESTORING" in states, states  # FAULT only once the restore has ended
    text = msg()
    assert "SetpointChanged" in text and QE01 in text and "NOT restored" in text, text
    assert "clamped by the IOC at DRVH = -3.45" in text, text  # the restore's write, not "refused"
    # raised at the failure, not at the next start
    unrestored = epics.PV(PREFIX + "UNRESTORED").get_with_metadata(form="time", as_string=True, use_monitor=False)
    assert unrestored["value"] == run_id and unrestored["severity"] == 1
    store = RunStore(store_path)
    evaluations = store.evaluations(run_id)
    tolerance = SMALL["variables"][2]["atol"]
    # an evaluation counts only if the machine held its setting: every observed one did
    assert all(abs(e.readbacks[QE01] - e.x[QE01]) <= 2 * tolerance for e in evaluations if e.observed)
    flagged = [e for e in evaluations if not e.observed]
    assert all(any("setpoint changed under the run" in f for f in e.flags) for e in flagged)
    assert store.run(run_id).status == "fault"
    # the limit back where it was, RESTORE succeeds and clears UNRESTORED
    assert epics.caput(QE01 + ".DRVH", -1.08076, wait=True, timeout=5) == 1
    epics.caput(PREFIX + "TARGET_RUN", run_id, wait=True)
    assert command("RESTORE") == 1
    assert wait_state({"IDLE", "FAULT"}) == "IDLE" and setpoints() == OPERATOR, msg()
    time.sleep(0.3)
    assert get("UNRESTORED", as_string=True) == ""


def test_a_long_refusal_keeps_its_outcome_in_msg_and_all_of_it_in_last_refusal(machine, configs):
    # every variable's box leaves its drive limits: MSG names two and how many more, and still ends with
    # the outcome; LAST_REFUSAL has all of them
    wide = [{**v, "low": -20.0, "high": 20.0, "name": v["name"]} for v in SMALL["variables"]]
    many = wide + [
        {"name": q, "unit": "kG", "low": -20.0, "high": 20.0, "atol": 0.01, "rtol": 0.0}
        for q in ("QUAD:IN20:441:BCTRL", "QUAD:IN20:511:BCTRL", "QUAD:IN20:525:BCTRL")
    ]
    name = config(configs, "too_wide", variables=many, initial={"kind": "current"})
    assert command("START", name) == 0
    text, whole = msg(), get("LAST_REFUSAL.VAL$", as_string=True, count=4096)
    assert len(text.encode()) <= 255 and text.endswith("; nothing was written"), text
    assert "and 4 more" in text, text
    assert all(v["name"] in whole for v in many) and whole.endswith("nothing was written"), whole
