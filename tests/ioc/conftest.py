"""The simulated IOCs as subprocesses on this session's ports, one per machine, for this folder.

Package scope (not session): the IOC is stopped when this folder's tests end, so the port is free
for another folder's fixture. Between tests each machine is reset through its RESET PV.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from ca_helpers import ServerProcess, sim_ioc_argv

from ioc_sim.control import SimControl

# The AMIS IOC runs with a mismatch, so the tests see the mismatched model served over CA.
AMIS_MISMATCH = {
    "input_offset": {"AMIS:Q2:CURRENT": 0.5},
    "input_scale": {"AMIS:Q4:CURRENT": 1.05},
    "output_scale": {"transmission": 0.9},
}


@pytest.fixture(scope="package")
def injector_ioc(ca_ports):
    argv = sim_ioc_argv("injector", "--slew", "2.0")
    with ServerProcess(argv, ca_ports.server_env(ca_ports.ioc), ready_pv="SIM:INJECTOR:TICK") as ioc:
        yield ioc


@pytest.fixture(scope="package")
def amis_mismatch_file(tmp_path_factory) -> Path:
    import yaml

    path = tmp_path_factory.mktemp("amis") / "mismatch.yaml"
    path.write_text(yaml.safe_dump(AMIS_MISMATCH))
    return path


@pytest.fixture(scope="package")
def amis_ioc(ca_ports, amis_mismatch_file):
    argv = sim_ioc_argv("amis", "--slew", "2.0", "--mismatch", str(amis_mismatch_file))
    with ServerProcess(argv, ca_ports.server_env(ca_ports.ioc_aux), ready_pv="SIM:AMIS:TICK") as ioc:
        yield ioc


@pytest.fixture
def injector(injector_ioc) -> SimControl:
    sim = SimControl("injector")
    sim.reset()
    return sim


@pytest.fixture
def amis(amis_ioc) -> SimControl:
    sim = SimControl("amis")
    sim.reset()
    return sim
