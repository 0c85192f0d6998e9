"""The README's "Adding a machine", followed: one folder (this one) and one registry entry (machine.py,
named in HERON_MACHINES), and then the CLI, the simulated IOC and the daemon know the machine."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import epics
import pytest
import yaml
from ca_helpers import ServerProcess, sim_ioc_argv

from models.io import load_model
from models.registry import PLUGINS_ENV, machine
from service.store import RunStore

pytestmark = pytest.mark.timeout(180)

# `python -m` imports no plugin from the working directory: PYTHONPATH says where this one lies
PLUGIN = {PLUGINS_ENV: "tests.parabola.machine", "PYTHONPATH": str(Path(__file__).parents[2])}
PREFIX = "PB:"
QUAD = {"unit": "kG", "low": -1.0, "high": 1.0, "atol": 0.005, "rtol": 0.0, "max_travel": 1.0}
CONFIG = {
    "variables": [{"name": "PARA:Q1:BCTRL", **QUAD}, {"name": "PARA:Q2:BCTRL", **QUAD}],
    "objective": {"name": "spot", "pvs": {"s": "PARA:SPOT"}, "expression": "s", "direction": "minimize"},
    "prior": {"model": "sim:parabola", "weight": {"kind": "fixed", "w": 1.0}},
    "initial": {"kind": "current"},
    "steps": 3,
    "end_action": "set_best",
    "settle": {"timeout": 10.0, "poll": 0.02},
}


def heron(*argv: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "service.cli", *argv], env={**os.environ, **PLUGIN, **(env or {})},
                          capture_output=True, text=True, timeout=120)


def test_the_registry_finds_the_machine_and_its_simulator(monkeypatch):
    with pytest.raises(KeyError, match="unknown machine 'parabola'"):
        machine("parabola")
    monkeypatch.setenv(PLUGINS_ENV, PLUGIN[PLUGINS_ENV])
    entry = machine("parabola")
    assert entry.simulate().evaluate({"PARA:Q1:BCTRL": 0.3, "PARA:Q2:BCTRL": -0.2})["PARA:SPOT"] == pytest.approx(0.1)


def test_the_cli_serves_its_pvs_and_trains_it(tmp_path):
    listed = heron("sim-ioc", "--machine", "parabola", "--list-pvs")
    assert listed.returncode == 0, listed.stderr
    rows = dict(line.split("\t")[0::2] for line in listed.stdout.splitlines() if "\t" in line)
    assert rows["PARA:Q1:BCTRL"] == "RW" and rows["PARA:Q1:BACT"] == "RO" and rows["PARA:SPOT"] == "RO"
    assert "SIM:PARABOLA:TICK" in rows
    trained = heron("train", "parabola", "--quick", "--out", str(tmp_path), "--no-progress")
    assert trained.returncode == 0, trained.stderr
    surrogate = load_model(tmp_path / "parabola" / "model.yaml")
    assert surrogate.input_names == ["PARA:Q1:BCTRL", "PARA:Q2:BCTRL"] and surrogate.output_names == ["PARA:SPOT"]


@pytest.fixture(scope="module")  # a package fixture defined in a test module would last to the session's end
def served(ca_ports, tmp_path_factory):
    """The parabola's IOC and a daemon that tunes it, as two processes over CA on this session's ports."""
    configs = tmp_path_factory.mktemp("configs")
    (configs / "parabola.yaml").write_text(yaml.safe_dump(CONFIG))
    store = tmp_path_factory.mktemp("store") / "runs.sqlite"
    ioc = ServerProcess(sim_ioc_argv("parabola", "--slew", "5", "--noise", "0"),
                        {**ca_ports.server_env(ca_ports.ioc), **PLUGIN}, ready_pv="SIM:PARABOLA:TICK")
    daemon = ServerProcess([sys.executable, "-m", "service.cli", "--log-json", "serve", "--prefix", PREFIX,
                            "--configs", str(configs), "--store", str(store)],
                           {**ca_ports.server_env(ca_ports.daemon), **PLUGIN}, ready_pv=PREFIX + "HEARTBEAT")
    with ioc, daemon:
        yield store


def test_the_daemon_tunes_it_through_the_ioc(served):
    get = lambda name, **kw: epics.caget(PREFIX + name, use_monitor=False, timeout=5, **kw)  # noqa: E731
    start = epics.caget("PARA:SPOT", use_monitor=False, timeout=5)
    seq = get("CMD_SEQ")
    assert epics.caput(PREFIX + "CONFIG", "parabola", wait=True) == 1
    assert epics.caput(PREFIX + "CMD", "START", wait=True) == 1
    assert get("CMD_SEQ") == seq + 1, get("MSG.VAL$", as_string=True, count=256)
    deadline = time.monotonic() + 120
    while get("STATE", as_string=True) not in ("DONE", "FAULT") and time.monotonic() < deadline:
        time.sleep(0.1)
    assert get("STATE", as_string=True) == "DONE", get("MSG.VAL$", as_string=True, count=256)
    store = RunStore(served)
    run = store.run()
    evaluations = store.evaluations(run.id)
    store.close()
    assert [e.kind for e in evaluations] == ["initial"] + ["step"] * 3
    # a perfect prior (the machine's own simulator) finds the centre in its first step
    assert run.best_objective < 0.15 < start
    assert epics.caget("PARA:Q1:BCTRL", use_monitor=False, timeout=5) == pytest.approx(0.3, abs=0.05)
