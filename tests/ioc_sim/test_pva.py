"""`heron sim-ioc --protocols ca,pva`: the simulated injector over PV Access too, as Heron's PvaMachine
reads and writes it: drive limits from the setpoints' control limits (the CA record's DRVL/DRVH), a write
completed and read back over both protocols, an output with its timestamp, and a simulated screen camera
whose image moments give the beam sizes the IOC's size PVs show."""

from __future__ import annotations

import time

import epics
import pytest
from ca_helpers import ServerProcess, sim_ioc_argv

from service.ca_server import free_port

pytest.importorskip("p4p")
pytestmark = pytest.mark.timeout(180)
Q = "QUAD:IN20:361:BCTRL"
SCREEN, SIZES = "OTRS:IN20:571:Image", ("OTRS:IN20:571:XRMS", "OTRS:IN20:571:YRMS")


@pytest.fixture(scope="module")
def pva_ioc(ca_ports):
    # the daemon's spare port: this package's IOCs hold ioc and ioc_aux
    env = {**ca_ports.server_env(ca_ports.daemon_aux), "EPICS_PVAS_SERVER_PORT": str(free_port())}
    argv = sim_ioc_argv("injector", "--prefix", "PV:", "--protocols", "ca,pva", "--slew", "50",
                        "--screen", f"{SCREEN}={SIZES[0]},{SIZES[1]}", "--noise", "0")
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


def test_the_sim_iocs_screen_shows_the_beam_sizes_its_size_pvs_show(pva_ioc):
    from service.machine.pva import PvaMachine

    image = f"PV:{SCREEN}?background=20&threshold=0.01&pixel_size=25"  # the camera's dark level and pixel
    machine = PvaMachine(get_timeout=10.0)
    try:
        deadline = time.monotonic() + 10.0  # a new frame follows the sizes within a scan period or so
        while True:
            got = machine.read([f"{image}#sigma_x", f"{image}#sigma_y"])
            sizes = [got[f"{image}#sigma_x"].value, got[f"{image}#sigma_y"].value]
            shown = [epics.caget(f"PV:{pv}", timeout=10, use_monitor=False) for pv in SIZES]
            # the threshold's cut of the tails: about 2 % small (tests/service/machine/test_image.py)
            if sizes == pytest.approx(shown, rel=0.04) or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        assert sizes == pytest.approx(shown, rel=0.04)
    finally:
        machine.close()
