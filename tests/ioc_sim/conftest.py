"""The simulated IOCs as subprocesses on this session's ports, one per machine, for this folder.

Package scope (not session): the IOCs stop when this folder's tests end, so the ports are free for
another folder's fixtures. Both start together. Between tests each machine is reset through its
RESET PV.
"""

from __future__ import annotations

import pytest
import yaml
from ca_helpers import ServerProcess, sim_ioc_argv

from ioc_sim.control import SimControl

# The AMIS IOC runs with a mismatch, so the tests see the mismatched model served over CA.
AMIS_MISMATCH = {
    "input_offset": {"AMIS:Q2:CURRENT": 0.5},
    "input_scale": {"AMIS:Q4:CURRENT": 1.05},
    "output_scale": {"transmission": 0.9},
}


@pytest.fixture(scope="package")
def iocs(ca_ports, tmp_path_factory) -> dict[str, ServerProcess]:
    mismatch = tmp_path_factory.mktemp("amis") / "mismatch.yaml"
    mismatch.write_text(yaml.safe_dump(AMIS_MISMATCH))
    servers = {
        "injector": ServerProcess(
            sim_ioc_argv("injector", "--slew", "2.0"), ca_ports.server_env(ca_ports.ioc), "SIM:INJECTOR:TICK"
        ),
        "amis": ServerProcess(
            sim_ioc_argv("amis", "--slew", "2.0", "--mismatch", str(mismatch)),
            ca_ports.server_env(ca_ports.ioc_aux),
            "SIM:AMIS:TICK",
        ),
    }
    try:
        for server in servers.values():
            server.launch()
        for server in servers.values():
            server.wait_ready()
        yield servers
    finally:
        for server in servers.values():
            server.stop()


@pytest.fixture
def injector(iocs) -> SimControl:
    sim = SimControl("injector")
    sim.reset()
    return sim


@pytest.fixture
def amis(iocs) -> SimControl:
    sim = SimControl("amis")
    sim.reset()
    return sim
