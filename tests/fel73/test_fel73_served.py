"""fel73 over Channel Access with the shipped run config (shortened to 2 steps): served by its simulated
IOC and tuned by the daemon, two processes that import torch (110 s on the loaded 2-core box: marked slow);
and, in the default run, one daemon process with the simulated machine and the engine inside it
(`--machine sim:fel73 --engine inline`: 22 s at load 3-6, 13 s of CPU)."""

from __future__ import annotations

import math
import sys
import time

import epics
import pytest
import yaml
from ca_helpers import ServerProcess, sim_ioc_argv

from ioc_sim.cli import add_arguments
from ioc_sim.cli import run as sim_ioc_run
from models.fel73 import FEL73_INPUTS, PULSE_ENERGY
from service.site_files import CONFIGS
from service.store import RunStore

pytestmark = pytest.mark.timeout(240)

PREFIX = "FEL:"
CONFIG = CONFIGS / "fel73.yaml"  # shipped as package data, listed by the daemon's CONFIGS


def test_list_pvs_names_every_quad_its_readback_and_the_outputs(capsys):
    import argparse

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert sim_ioc_run(parser.parse_args(["--machine", "fel73", "--list-pvs"])) == 0
    rows = dict(line.split("\t")[0::2] for line in capsys.readouterr().out.splitlines() if "\t" in line)
    for c in FEL73_INPUTS:
        assert rows[c.name] == "RW" and rows[c.name.replace(":BCTRL", ":BACT")] == "RO"
    assert rows[PULSE_ENERGY] == "RO" and rows["bmag_x_und"] == "RO" and "SIM:FEL73:TICK" in rows


@pytest.fixture(scope="module")
def served(ca_ports, tmp_path_factory):
    """The fel73 IOC and a daemon with the shipped config cut to 2 steps, as two processes on loopback."""
    config = yaml.safe_load(CONFIG.read_text())
    config["steps"] = 2
    configs = tmp_path_factory.mktemp("configs")
    (configs / "fel73.yaml").write_text(yaml.safe_dump(config))
    store = tmp_path_factory.mktemp("store") / "runs.sqlite"
    ioc = ServerProcess(sim_ioc_argv("fel73", "--slew", "5", "--readback-noise", "1e-5", "--noise", "0.02"),
                        ca_ports.server_env(ca_ports.ioc), ready_pv="SIM:FEL73:TICK")
    daemon = ServerProcess([sys.executable, "-m", "service.cli", "--log-json", "serve", "--prefix", PREFIX,
                            "--configs", str(configs), "--store", str(store)],
                           ca_ports.server_env(ca_ports.daemon), ready_pv=PREFIX + "HEARTBEAT")
    with ioc, daemon:
        yield store


@pytest.mark.slow
def test_the_ioc_serves_the_tracking_at_the_design(served):
    energy = epics.caget(PULSE_ENERGY, use_monitor=False, timeout=5)
    assert energy == pytest.approx(2.298, rel=0.1)  # the design, with 2 % noise
    quad = FEL73_INPUTS[40]
    assert epics.caget(quad.name + ".DRVH", use_monitor=False, timeout=5) == pytest.approx(quad.high)


@pytest.mark.slow
def test_the_daemon_runs_the_fel73_config_over_ca(served):
    get = lambda name, **kw: epics.caget(PREFIX + name, use_monitor=False, timeout=5, **kw)  # noqa: E731
    seq = get("CMD_SEQ")
    assert epics.caput(PREFIX + "CONFIG", "fel73", wait=True) == 1
    assert epics.caput(PREFIX + "CMD", "START", wait=True, timeout=60) == 1
    assert get("CMD_SEQ") == seq + 1, get("MSG", as_string=True, count=256)
    deadline = time.monotonic() + 150
    while get("STATE", as_string=True) not in ("DONE", "FAULT") and time.monotonic() < deadline:
        time.sleep(0.1)
    assert get("STATE", as_string=True) == "DONE", get("MSG", as_string=True, count=256)
    assert len(get("VAR_NAMES")) == 73
    store = RunStore(served)
    run = store.run()
    evaluations = store.evaluations(run.id)
    store.close()
    assert [e.kind for e in evaluations] == ["initial"] * 3 + ["step"] * 2
    assert all(math.isfinite(e.objective) for e in evaluations)
    # three random settings of the ±20 % box rarely lase; the NN prior's steps, a quarter range at a time
    # towards its optimum (the design), do
    assert max(e.objective for e in evaluations[3:]) > 0.1
    design = {c.name: c.default for c in FEL73_INPUTS}
    restored = {c.name: epics.caget(c.name, use_monitor=False, timeout=5) for c in FEL73_INPUTS[:5]}
    assert restored == pytest.approx({k: design[k] for k in restored}, abs=1e-9)  # end action: restore


def test_one_process_serves_the_run_control_pvs_and_tunes_sim_fel73_over_ca(ca_ports, tmp_path):
    """`heron serve --machine sim:fel73 --engine inline`: the run-control PVs over CA, the machine and the
    engine in the daemon's own process (no IOC, no engine worker), the shipped config for 2 steps."""
    prefix = "FELSIM:"
    config = yaml.safe_load(CONFIG.read_text())
    config["steps"] = 2
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "fel73.yaml").write_text(yaml.safe_dump(config))
    store = tmp_path / "runs.sqlite"
    argv = [sys.executable, "-m", "service.cli", "--log-json", "serve", "--prefix", prefix, "--machine", "sim:fel73",
            "--engine", "inline", "--configs", str(tmp_path / "configs"), "--store", str(store)]
    get = lambda name, **kw: epics.caget(prefix + name, use_monitor=False, timeout=5, **kw)  # noqa: E731
    with ServerProcess(argv, ca_ports.server_env(ca_ports.daemon_aux), ready_pv=prefix + "HEARTBEAT"):
        assert "fel73" in get("CONFIGS", as_string=True)
        assert epics.caput(prefix + "CONFIG", "fel73", wait=True) == 1
        assert epics.caput(prefix + "CMD", "START", wait=True, timeout=60) == 1
        deadline = time.monotonic() + 90
        while get("STATE", as_string=True) not in ("DONE", "FAULT") and time.monotonic() < deadline:
            time.sleep(0.1)
        assert get("STATE", as_string=True) == "DONE", get("MSG", as_string=True, count=256)
        assert len(get("VAR_NAMES")) == len(get("VAR_VALUES")) == 73  # the 128-long waveforms hold all quads
    runs = RunStore(store)
    evaluations = runs.evaluations(runs.run().id)
    runs.close()
    assert [e.kind for e in evaluations] == ["initial"] * 3 + ["step"] * 2
    # the NN prior's first step, a quarter range per quad (max_travel) towards its optimum, beats the random
    # starts (measured: 2.09 mJ after 1.20, 0.0 and 0.0 mJ; the design gives 2.30)
    assert evaluations[3].objective > 1.5 > max(e.objective for e in evaluations[:3])
