"""`heron sim-ioc --protocols ca,pva`: the simulated injector over PV Access too, as Heron's PvaMachine
reads and writes it: drive limits from the setpoints' control limits (the CA record's DRVL/DRVH), a write
completed and read back over both protocols, an output with its timestamp, and a simulated screen camera
whose image moments give the beam sizes the IOC's size PVs show, and a run whose objective is read from it."""

from __future__ import annotations

import time

import epics
import pytest
import yaml
from ca_helpers import ServerProcess, serve_argv, sim_ioc_argv

from service.ca_server import free_port

pytest.importorskip("p4p")
pytestmark = pytest.mark.timeout(180)
Q = "QUAD:IN20:361:BCTRL"
SCREEN, SIZES = "OTRS:IN20:571:Image", ("OTRS:IN20:571:XRMS", "OTRS:IN20:571:YRMS")
PIXEL = 60  # µm: the run's largest beams (1.5 mm rms) well inside the 256-pixel screen


@pytest.fixture(scope="module")
def pva_ioc(ca_ports):
    # the daemon's spare port: this package's IOCs hold ioc and ioc_aux
    env = {**ca_ports.server_env(ca_ports.daemon_aux), "EPICS_PVAS_SERVER_PORT": str(free_port())}
    argv = sim_ioc_argv("injector", "--prefix", "PV:", "--protocols", "ca,pva", "--slew", "50",
                        "--screen", f"{SCREEN}={SIZES[0]},{SIZES[1]}", "--screen-pixel", str(PIXEL), "--noise", "0")
    with ServerProcess(argv, env, ready_pv="PV:SIM:INJECTOR:TICK") as server:
        yield server


def test_the_sim_ioc_over_pva_as_heron_reads_and_writes_it(pva_ioc):
    from service.machine.pva import PvaMachine

    machine = PvaMachine(get_timeout=10.0)
    try:
        ((low, high),) = machine.drive_limits([f"PV:{Q}"]).values()
        assert (low, high) == pytest.approx((epics.caget(f"PV:{Q}.DRVL", timeout=10, use_monitor=False),
                                             epics.caget(f"PV:{Q}.DRVH", timeout=10, use_monitor=False)))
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

    image = f"PV:{SCREEN}?background=20&threshold=0.01&pixel_size={PIXEL}"  # the camera's dark level and pixel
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


def test_a_run_whose_objective_is_read_from_the_screen_reaches_done(pva_ioc, ca_ports, tmp_path):
    from service.store import RunStore

    image = f"pva://PV:{SCREEN}?background=20&threshold=0.01&pixel_size={PIXEL}"
    run = {
        "variables": [{"name": q, "setpoint": f"PV:{q}", "readback": f"PV:{q.replace('BCTRL', 'BACT')}",
                       "low": low, "high": high, "atol": 0.01, "rtol": 0.0, "max_travel": 1.0}
                      for q, low, high in (("QUAD:IN20:361:BCTRL", -4.0, -2.0), ("QUAD:IN20:371:BCTRL", 1.5, 3.5))],
        "objective": {"name": "size", "unit": "um", "pvs": {"sx": f"{image}#sigma_x", "sy": f"{image}#sigma_y"},
                      "expression": "sqrt(sx**2 + sy**2)", "direction": "minimize"},
        # the size PVs over CA too, as a constraint that always holds: what the screen is checked against
        "constraints": [{"name": "xrms", "pv": f"PV:{SIZES[0]}", "below": 1e9}],
        "initial": {"kind": "fixed", "points": [{"QUAD:IN20:361:BCTRL": -3.0, "QUAD:IN20:371:BCTRL": 2.5}]},
        "steps": 2, "settle": {"timeout": 20.0, "poll": 0.05, "delay": 0.5}, "end_action": "restore",
    }
    configs = tmp_path / "configs"
    configs.mkdir()
    (configs / "screen.yaml").write_text(yaml.safe_dump(run))
    store = tmp_path / "runs.sqlite"
    # this package's IOCs hold ioc, ioc_aux and daemon_aux: the daemons' own port is free while it runs
    with ServerProcess(serve_argv("SCR:", configs, store, "--engine", "inline"),
                       ca_ports.server_env(ca_ports.daemon), ready_pv="SCR:HEARTBEAT") as daemon:
        assert daemon.alive
        assert epics.caput("SCR:CONFIG", "screen", wait=True, timeout=10) == 1
        epics.caput("SCR:CMD", "START", wait=True, timeout=60)
        deadline = time.monotonic() + 120
        while epics.caget("SCR:STATE", as_string=True, use_monitor=False) not in ("DONE", "FAULT"):
            assert time.monotonic() < deadline, epics.caget("SCR:MSG.VAL$", as_string=True)
            time.sleep(0.2)
        assert epics.caget("SCR:STATE", as_string=True, use_monitor=False) == "DONE", \
            epics.caget("SCR:MSG.VAL$", as_string=True)
    evaluations = RunStore(store).evaluations(RunStore(store).run().id)
    assert len(evaluations) == 3 and all(e.observed for e in evaluations)
    for e in evaluations:  # the screen's horizontal size where the IOC's XRMS PV said the beam was
        assert e.channel_values[f"{image}#sigma_x"] == pytest.approx(e.channel_values[f"PV:{SIZES[0]}"], rel=0.04)
