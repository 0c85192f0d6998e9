"""`heron sim-ioc --protocols ca,pva`: the simulated injector over PV Access too, as Heron's PvaMachine
reads and writes it: drive limits from the setpoints' control limits (the CA record's DRVL/DRVH), a write
completed and read back over both protocols, an output with its timestamp."""

from __future__ import annotations

import epics
import pytest
from ca_helpers import ServerProcess, sim_ioc_argv

from service.ca_server import free_port

pytest.importorskip("p4p")
pytestmark = pytest.mark.timeout(180)
Q = "QUAD:IN20:361:BCTRL"


@pytest.fixture(scope="module")
def pva_ioc(ca_ports):
    # the daemon's spare port: this package's IOCs hold ioc and ioc_aux
    env = {**ca_ports.server_env(ca_ports.daemon_aux), "EPICS_PVAS_SERVER_PORT": str(free_port())}
    argv = sim_ioc_argv("injector", "--prefix", "PV:", "--protocols", "ca,pva", "--slew", "50")
    with ServerProcess(argv, env, ready_pv="PV:SIM:INJECTOR:TICK") as server:
        yield server


def test_the_sim_ioc_over_pva_as_heron_reads_and_writes_it(pva_ioc):
    from service.machine.pva import PvaMachine

    machine = PvaMachine(get_timeout=10.0)
    try:
        ((low, high),) = machine.drive_limits([f"PV:{Q}"]).values()
        assert (low, high) == pytest.approx((epics.caget(f"PV:{Q}.DRVL", timeout=10),
                                             epics.caget(f"PV:{Q}.DRVH", timeout=10)))
        target = round(low + 0.25 * (high - low), 4)
        machine.write({f"PV:{Q}": target}, "test")
        assert machine.read([f"PV:{Q}"])[f"PV:{Q}"].value == pytest.approx(target)
        assert epics.caget(f"PV:{Q}", timeout=10) == pytest.approx(target)  # one PV, both protocols
        size = machine.read(["PV:OTRS:IN20:571:XRMS"])["PV:OTRS:IN20:571:XRMS"]
        assert size.value > 0 and size.timestamp > 0
    finally:
        machine.close()
