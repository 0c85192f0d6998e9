"""Session-wide Channel Access set-up for tests that talk to servers on loopback.

pyepics reads the EPICS_CA_* environment once, at its first CA call, so the ports of every server
this session may start are chosen here, at import, before any test touches CA. Each server gets its
own port (two on one port hide each other) and is listed as 127.0.0.1:PORT in the address list.
"""

from __future__ import annotations

import os
from dataclasses import astuple, dataclass

import pytest

from service.ca_server import free_port, loopback_pva_env
from service.machine.epics import start_repeater


@dataclass(frozen=True)
class CAPorts:
    ioc: int
    ioc_aux: int
    daemon: int
    daemon_aux: int  # a second daemon, e.g. with other access rules, beside the package's own

    def server_env(self, port: int) -> dict[str, str]:
        """Environment for a server subprocess that must serve on `port`."""
        return {**os.environ, "EPICS_CA_SERVER_PORT": str(port)}


PORTS = CAPorts(ioc=free_port(), ioc_aux=free_port(), daemon=free_port(), daemon_aux=free_port())
REPEATER_PORT = free_port()
PVA_SEARCH_PORT = free_port()
os.environ.update(
    {
        # This session's own repeater and beacon port: a restarted server's beacons tell the clients
        # here to search again at once. Without them a channel whose server had been gone for minutes
        # waits out libca's search backoff (111 s after a 150 s outage): under load, past a fixture's
        # timeout. The beacons go to 127.0.0.1, since a repeater bound to loopback hears nothing sent to
        # 127.255.255.255; a server beaconing to a port where none listens logs an error per beacon,
        # which this session's repeater, always up, spares it.
        "EPICS_CA_REPEATER_PORT": str(REPEATER_PORT),
        "EPICS_CAS_BEACON_PORT": str(REPEATER_PORT),
        "EPICS_CA_ADDR_LIST": " ".join(f"127.0.0.1:{p}" for p in astuple(PORTS)),
        "EPICS_CA_AUTO_ADDR_LIST": "NO",
        "EPICS_CAS_BEACON_ADDR_LIST": "127.0.0.1",
        "EPICS_CAS_AUTO_BEACON_ADDR_LIST": "NO",
        "EPICS_CAS_INTF_ADDR_LIST": "127.0.0.1",
        "EPICS_CA_MAX_ARRAY_BYTES": "1000000",
        **loopback_pva_env(PVA_SEARCH_PORT),  # PV Access likewise, searched on this session's own UDP port
    }
)
start_repeater()  # after the environment above and before any CA call, at which libca registers with it


@pytest.fixture(scope="session")
def ca_ports() -> CAPorts:
    return PORTS
