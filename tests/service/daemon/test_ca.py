"""The daemon and the simulated IOC as separate processes, talking Channel Access on loopback."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import epics
import pytest

from service.store import RunStore
from tests.service.daemon.conftest import OPERATOR, command, get, msg, setpoints, state, wait_state

pytestmark = pytest.mark.timeout(180)


def start(config, store_path, timeout=60.0) -> str:
    """START `config`; return the id of the new run once the daemon has stored it."""
    store = RunStore(store_path)
    before = {r.id for r in store.runs()}
    assert command("START", config) == 1
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < timeout:
            new = [r.id for r in store.runs() if r.id not in before]
            if new:
                return new[0]
            time.sleep(0.05)
    finally:
        store.close()
    raise AssertionError(f"no new run within {timeout} s: {msg()}")


def wait_evaluations(store_path, run_id, n, timeout=60.0):
    store = RunStore(store_path)
    t0 = time.monotonic()
    try:
        while time.monotonic() - t0 < timeout:
            run = store.run(run_id)
            if run.n_evaluations >= n:
                return run
            time.sleep(0.05)
    finally:
        store.close()
    raise AssertionError(f"fewer than {n} evaluations after {timeout} s (state {state()}: {msg()})")


def test_start_runs_to_done_with_improvement_and_data_in_the_store(machine, store_path):
    run_id = start("small", store_path)
    assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
    store = RunStore(store_path)
    run = store.run(run_id)
    evals = store.evaluations(run.id)
    assert run.status == "done" and run.id == get("RUN_ID") and len(evals) == 2 + 5
    assert min(e.objective for e in evals[2:]) < min(e.objective for e in evals[:2])
    assert get("OBJ_BEST") == pytest.approx(min(e.objective for e in evals))
    assert get("STEP") == 5 and get("MAX_STEPS") == 5
    assert list(get("VAR_INITIAL")) == pytest.approx(list(OPERATOR.values()), abs=1e-9)
    assert all(math.isfinite(e.objective) and e.observed for e in evals)
    assert setpoints() == pytest.approx(OPERATOR, abs=1e-12)  # end action: restore
    assert len(store.writes(run.id)) >= 7


def test_abort_mid_run_restores_the_snapshot_exactly(machine, store_path):
    run_id = start("long", store_path)
    wait_evaluations(store_path, run_id, 3)
    assert command("ABORT") == 1
    assert wait_state({"IDLE", "FAULT"}) == "IDLE", msg()
    assert "snapshot restored" in msg()
    assert setpoints() == OPERATOR  # exactly the values read at the start
    assert RunStore(store_path).run(run_id).status == "aborted"


def test_malformed_config_is_refused_with_a_clear_msg_and_nothing_written(machine, store_path):
    n_runs = len(RunStore(store_path).runs())
    assert command("START", "broken") == 0
    text = msg()
    assert "START refused" in text and "broken.yaml" in text and "steps" in text and "variables.0" in text
    assert command("START", "no_such_config") == 0 and "no run config 'no_such_config'" in msg()
    assert command("STOP") == 0 and "no run to stop" in msg()
    assert state() in ("IDLE", "DONE")
    assert len(RunStore(store_path).runs()) == n_runs and setpoints() == OPERATOR


def test_invalid_and_nan_readings_are_retried_never_fed_to_the_gp(machine, store_path):
    run_id = start("small", store_path)
    # Each fault stays on until 1 s after the next write, so that the step's measurement meets it; if
    # the daemon was already measuring (no write comes: the measurement waits out the fault), for 2 s +
    # 1 s. Either way well inside the 5 s retry budget. The next evaluation is awaited before the next fault.
    store = RunStore(store_path)
    for fault in ("invalid", "nan"):
        run = wait_evaluations(store_path, run_id, 3)
        n, n_writes = run.n_evaluations, len(store.writes(run.id))
        machine.fault(fault)
        t0 = time.monotonic()
        while len(store.writes(run.id)) == n_writes and time.monotonic() - t0 < 2.0:
            time.sleep(0.02)
        time.sleep(1.0)
        machine.fault(fault, on=False)
        wait_evaluations(store_path, run_id, n + 1)
    assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
    evals = store.evaluations(run_id)
    assert all(e.objective is not None and math.isfinite(e.objective) and e.observed for e in evals)
    hit = [e for e in evals if any(f.startswith("discarded sample: OTRS:IN20:571:XRMS") for f in e.flags)]
    assert {e.severity["OTRS:IN20:571:XRMS"] for e in hit} == {3, 0}  # INVALID, and NaN without an alarm


def test_ioc_killed_mid_run_faults_then_restores_when_it_returns(machine, ioc, daemon, store_path):
    run_id = start("long", store_path)
    wait_evaluations(store_path, run_id, 3)
    ioc.process.kill()
    ioc.process.wait()
    # RESTORING while the restore retries against the dead IOC, FAULT once it has ended
    assert wait_state({"RESTORING"}, timeout=60) == "RESTORING"
    assert "FAULT" in msg() and daemon.alive
    ioc.start()  # a fresh IOC: every setpoint back at its default
    assert wait_state({"FAULT"}, timeout=60) == "FAULT"
    assert "snapshot restored" in msg(), msg()
    meta = epics.PV("HT:STATE").get_with_metadata(form="time", use_monitor=False, timeout=5)
    assert meta["severity"] == 2  # MAJOR
    assert setpoints() == OPERATOR and daemon.alive
    assert RunStore(store_path).run(run_id).status == "fault"


def test_daemon_killed_mid_run_keeps_every_committed_evaluation(machine, daemon, store_path):
    run_id = start("long", store_path)
    wait_evaluations(store_path, run_id, 3)
    os.kill(daemon.process.pid, signal.SIGKILL)
    daemon.process.wait()
    store = RunStore(store_path)
    run = store.run(run_id)
    committed = store.evaluations(run.id)
    assert len(committed) >= 3
    daemon.start()
    assert state() == "IDLE" and "interrupted" in msg()
    after = RunStore(store_path)
    assert after.run(run.id).status == "interrupted"
    kept = [(e.idx, e.x, e.objective) for e in after.evaluations(run.id)]
    assert kept == [(e.idx, e.x, e.objective) for e in committed]
    # the operator decides: put the machine back as it was before the run
    assert command("RESTORE") == 1
    assert wait_state({"IDLE", "FAULT"}) == "IDLE" and "snapshot restored" in msg(), msg()
    assert setpoints() == OPERATOR


def test_container_health_check_asks_the_daemon_itself_not_the_gateway(machine, ca_ports):
    script = Path(__file__).parents[3] / "deploy" / "container" / "healthcheck.py"
    # as in the container: the env file's address list names the machine's gateway (here one that never answers)
    env = {**ca_ports.server_env(ca_ports.daemon), "EPICS_CA_ADDR_LIST": "192.0.2.1", "HERON_PREFIX": "HT:"}
    ok = subprocess.run([sys.executable, str(script)], env=env, timeout=30, capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run([sys.executable, str(script)], env={**env, "HERON_PREFIX": "NOBODY:"}, timeout=30,
                         capture_output=True, text=True)
    assert bad.returncode == 1 and f"no answer from 127.0.0.1:{ca_ports.daemon}" in bad.stderr


def test_every_log_line_is_json_and_a_runs_events_name_it(machine, daemon, store_path):
    run_id = start("small", store_path)
    assert wait_state({"DONE", "FAULT"}) == "DONE", msg()
    lines = [line.lstrip("<0123456789>") for line in daemon.log_path.read_text().splitlines() if line.strip()]
    bad = [line for line in lines if not line.startswith("{")]
    assert not bad, bad[:5]
    events = [json.loads(line) for line in lines]
    assert all({"event", "level", "logger", "timestamp"} <= set(e) for e in events)
    mine = [e for e in events if e.get("run_id") == run_id]
    kinds = {e["event"] for e in mine}
    assert {"run", "write", "evaluation", "run finished", "snapshot restored"} <= kinds, kinds
    writes = [e for e in events if e["event"] == "write"]
    assert all("run_id" in e for e in writes)  # every machine write says which run made it
    assert sum(e["run_id"] == run_id for e in writes) == len(RunStore(store_path).writes(run_id))
