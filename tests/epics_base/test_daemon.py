"""`heron serve` tuning a real EPICS base IOC over Channel Access and, every test again, over PV Access (its
qsrv): a run to DONE, drive limits read at START, ABORT, an alarm on the objective, a setpoint clamped by
the IOC under a run, and an IOC that goes away and comes back."""

from __future__ import annotations

import time

import epics
import pytest

from service.store import RunStore
from tests.epics_base.conftest import (
    OPERATOR,
    QUADS,
    command,
    get,
    msg,
    settle,
    wait_state,
)

pytestmark = pytest.mark.timeout(240)


def _setpoints() -> dict[str, float]:
    return {q: epics.caget(q, use_monitor=False) for q in QUADS}


def _wait(predicate, timeout: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return False


def test_a_run_reaches_done_and_puts_the_machine_back(machine, over, store_path):
    assert command("START", over("run")) == 1, msg()
    assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
    settle()
    assert _setpoints() == pytest.approx(OPERATOR, abs=1e-9)  # end_action restore: the snapshot, exactly
    evaluations = RunStore(store_path).evaluations(get("RUN_ID", as_string=True))
    assert len(evaluations) == 4 and all(e.observed for e in evaluations)
    for e in evaluations:  # each measured where the IOC's readbacks said the magnets were
        assert all(abs(e.readbacks[q] - e.x[q]) <= 0.01 for q in QUADS), (e.readbacks, e.x)


def test_a_box_outside_the_iocs_drive_limits_is_refused_at_start_and_nothing_is_written(machine, over):
    before = _setpoints()
    assert command("START", over("wide")) == 0
    assert "QUAD:IN20:361:BCTRL" in msg() and "drive limits" in msg() and "nothing was written" in msg(), msg()
    assert _setpoints() == before


def test_abort_restores_the_snapshot_at_once(machine, over):
    assert command("START", over("long")) == 1, msg()
    assert _wait(lambda: get("EVAL") >= 3), msg()
    assert command("ABORT") == 1
    assert wait_state({"IDLE"}, timeout=30) == "IDLE", msg()
    assert _setpoints() == pytest.approx(OPERATOR, abs=1e-9)
    assert not get("UNRESTORED")


def test_an_objective_in_major_alarm_faults_the_run_and_restores(machine, over):
    # the config's first point sends the horizontal size past the IOC's HIHI (2361 µm on its model)
    assert command("START", over("alarm")) == 1, msg()
    assert wait_state({"FAULT", "DONE"}, timeout=120) == "FAULT", msg()
    assert "MAJOR alarm on " in msg() and "OTRS:IN20:571:XRMS (HIHI)" in msg(), msg()  # the record's own status
    settle()
    assert _setpoints() == pytest.approx(OPERATOR, abs=1e-9) and not get("UNRESTORED", as_string=True)


def test_a_put_clamped_by_the_ioc_faults_the_run_and_a_restore_it_clamps_too_raises_unrestored(machine, over):
    # an operator lowers QUAD:IN20:371's DRVH under the run, below the second initial point (3.4) and
    # below the snapshot (2.4): EPICS clamps both the run's write and its restore
    assert command("START", over("slow")) == 1, msg()
    assert _wait(lambda: get("STATE", as_string=True) == "RUNNING")
    assert epics.caput(QUADS[1] + ".DRVH", 2.0, wait=True) == 1
    assert wait_state({"FAULT"}, timeout=60) == "FAULT", msg()
    assert "clamped by the IOC at DRVH = 2" in msg(), msg()
    unrestored = get("UNRESTORED", as_string=True)
    assert unrestored == get("RUN_ID", as_string=True), msg()
    # the operator puts the limit back and restores: the snapshot is written and the alarm clears
    assert epics.caput(QUADS[1] + ".DRVH", 4.31, wait=True) == 1
    assert command("RESTORE") == 1, msg()
    assert wait_state({"IDLE", "DONE"}, timeout=60), msg()
    assert _wait(lambda: not get("UNRESTORED", as_string=True), timeout=30), msg()
    settle()
    assert _setpoints() == pytest.approx(OPERATOR, abs=1e-9)


def test_a_run_mixing_pva_and_ca_pvs_reaches_done(machine, store_path):
    # QUAD:IN20:361's setpoint (and so its readback) and the horizontal size over PV Access, the rest over CA
    assert command("START", "mixed") == 1, msg()
    assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
    store, run_id = RunStore(store_path), get("RUN_ID", as_string=True)
    evaluations = store.evaluations(run_id)
    assert len(evaluations) == 4 and all(e.observed for e in evaluations)
    assert all(abs(e.readbacks[QUADS[0]] - e.x[QUADS[0]]) <= 0.01 for e in evaluations)
    writes = [w for w in store.writes(run_id) if w.pv == "pva://" + QUADS[0]]
    assert writes, "no write went to the PV Access setpoint"
    settle()
    assert _setpoints() == pytest.approx(OPERATOR, abs=1e-9)


# Last in the file: the daemon's channels to the rebooted IOC reconnect on libca's schedule, which on a busy
# box can outlast a later test's connect check at START (seen: the mixed run refused, its CA readbacks not
# connected yet).
def test_an_ioc_that_goes_away_faults_the_run_and_its_snapshot_is_restored_when_it_is_back(machine, over):
    assert command("START", over("long")) == 1, msg()
    assert _wait(lambda: get("EVAL") >= 2), msg()
    machine.stop(sig=9)  # the IOC crashes
    assert wait_state({"RESTORING", "FAULT"}, timeout=60), msg()
    machine.start()  # rebooted: its records at their defaults, not where the run or the operator left them
    assert wait_state({"FAULT"}, timeout=120) == "FAULT", msg()
    settle(timeout=90)
    # The IOC came back after the restore gave up: restore by hand, again while the daemon's channels to
    # the rebooted IOC have not reconnected yet (on a busy box, libca's reconnection takes a while)
    t0, restored_by_hand = time.monotonic(), False
    while get("UNRESTORED", as_string=True) and time.monotonic() - t0 < 120:
        assert command("RESTORE") == 1, msg()
        restored_by_hand = True
        time.sleep(0.5)
        assert _wait(lambda: get("STATE", as_string=True) != "RESTORING"), msg()
        if get("UNRESTORED", as_string=True):
            assert "cannot read" in msg(), msg()  # any other failure is the test's failure
            time.sleep(2.0)
    assert not get("UNRESTORED", as_string=True), msg()
    if restored_by_hand:  # a RESTORE ends IDLE; the run's own restore leaves it in FAULT
        assert wait_state({"IDLE", "DONE"}, timeout=60), msg()
        settle()
    assert _setpoints() == pytest.approx(OPERATOR, abs=1e-9)
