"""Bring your lab's model, over real Channel Access: a lume-torch model unlike Heron's (tests/lab_model.py)
served by `heron sim-ioc --model`, and the daemon tuning that IOC with the same file as its prior, named by
a path in the run config, trusted by --trusted-models. Also START's drive-limit check against the IOC's
DRVL/DRVH, and RUN_ID after refused starts."""

from __future__ import annotations

import sys
import time

import epics
import pytest
import yaml
from ca_helpers import ServerProcess

from ioc_sim.control import SimControl
from service.store import RunStore
from tests.lab_model import GUN, Q1, Q2, SIGMA, X, make_lab_model

P = "LH:"
RUN = {
    "variables": [
        {"name": Q1, "unit": "A", "low": -2.5, "high": 2.5, "atol": 0.01, "rtol": 0.0, "max_travel": 3.0},
        {"name": Q2, "unit": "A", "low": -2.5, "high": 2.5, "atol": 0.01, "rtol": 0.0, "max_travel": 3.0},
    ],
    "objective": {"pvs": {"s": SIGMA}, "expression": "s", "direction": "minimize", "max_retries": 100},
    "prior": {"model": "../lab/model_config.yaml", "trust": True},  # beside the configs folder
    "initial": {"kind": "current"},
    "steps": 4,
    "settle": {"timeout": 10.0, "poll": 0.02},
}

pytestmark = pytest.mark.timeout(240)


@pytest.fixture(scope="module")
def rig(ca_ports, tmp_path_factory):
    root = tmp_path_factory.mktemp("labrig")
    lume, path = make_lab_model(root / "lab")
    configs = root / "configs"
    configs.mkdir()
    (configs / "lab.yaml").write_text(yaml.safe_dump(RUN))
    wide = [{**RUN["variables"][0], "low": -3.5}, RUN["variables"][1]]  # Q1 past its DRVL of -3
    (configs / "wide.yaml").write_text(yaml.safe_dump({**RUN, "variables": wide}))
    (configs / "untrusted.yaml").write_text(yaml.safe_dump({**RUN, "prior": {"model": "../lab/model_config.yaml"}}))
    ioc = ServerProcess(
        [sys.executable, "-m", "ioc_sim", "--model", str(path), "--trust-model",
         "--noise", "0", "--readback-noise", "0", "--slew", "5"],
        ca_ports.server_env(ca_ports.ioc_aux), ready_pv="SIM:MODEL:TICK",
    )
    daemon = ServerProcess(
        [sys.executable, "-m", "service.cli", "--log-json", "serve", "--prefix", P, "--configs", str(configs),
         "--store", str(root / "runs.sqlite"), "--trusted-models", str(root / "lab")],
        ca_ports.server_env(ca_ports.daemon_aux), ready_pv=P + "HEARTBEAT",
    )
    try:
        for server in (ioc, daemon):  # both start together
            server.launch()
        for server in (ioc, daemon):
            server.wait_ready(90)
        yield lume, root
    finally:
        for server in (daemon, ioc):
            server.stop()


def get(name, **kw):
    return epics.caget(name, use_monitor=False, timeout=5, **kw)


def start(config: str) -> str:
    """START `config` through the PVs; the state it ends in (IDLE: refused, and CMD_SEQ not counted)."""
    seq = get(P + "CMD_SEQ")
    assert epics.caput(P + "CONFIG", config, wait=True, timeout=5) == 1
    assert epics.caput(P + "CMD", "START", wait=True, timeout=60) == 1  # completes once START is decided
    if get(P + "CMD_SEQ") == seq:
        assert get(P + "STATE", as_string=True) == "IDLE"
        return "IDLE"
    deadline = time.monotonic() + 180
    while (state := get(P + "STATE", as_string=True)) not in ("IDLE", "DONE", "FAULT") and time.monotonic() < deadline:
        time.sleep(0.1)
    return state


def test_the_ioc_serves_the_lab_model_at_its_defaults_with_its_read_only_input(rig):
    lume, _ = rig
    SimControl("model").reset()
    want = lume.evaluate({})  # lume-torch's own prediction, float32
    for name in (SIGMA, X):
        assert get(name) == pytest.approx(float(want[name]), rel=1e-6), name
    assert (get(Q1), get(Q2), get(GUN)) == (-2.0, 2.0, 5.0)
    assert not epics.get_pv(GUN).write_access and epics.get_pv(Q1).write_access
    assert (get(Q1 + ".DRVL"), get(Q1 + ".DRVH")) == (-3.0, 3.0)


def test_start_refuses_a_box_past_the_iocs_drive_limits_then_tunes_then_refuses_an_untrusted_prior(rig):
    _, root = rig
    SimControl("model").reset()
    assert start("wide") == "IDLE"
    msg = get(P + "MSG.VAL$", as_string=True, count=256)
    assert "drive limits: LAB:Q1:I [-3.5, 2.5] leaves [-3, 3]" in msg and "nothing was written" in msg, msg
    assert get(P + "RUN_ID", as_string=True) == ""
    assert get(Q1) == -2.0  # nothing was written

    assert start("lab") == "DONE", get(P + "MSG.VAL$", as_string=True, count=256)
    store = RunStore(root / "runs.sqlite")
    run = store.run()
    evals = store.evaluations(run.id)
    store.close()
    assert get(P + "RUN_ID", as_string=True) == run.id
    assert evals[0].x == {Q1: -2.0, Q2: 2.0} and all(e.prior_prediction is not None for e in evals)
    # From the defaults (σ ≈ 5.8 mm) toward the bowl's minimum (0.5 mm at Q1 = 1, Q2 = -0.5).
    assert run.best_objective < 0.5 * evals[0].objective, [e.objective for e in evals]

    assert start("untrusted") == "IDLE"
    msg = get(P + "MSG.VAL$", as_string=True, count=256)
    assert "START refused: prior.model: not trusted" in msg and "--trust-model" in msg and "prior.trust" in msg
    assert get(P + "RUN_ID", as_string=True) == ""  # not the last run's: this START never became a run
