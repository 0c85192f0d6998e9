"""An EPICS base IOC serving the injector (tests/epics_base_ioc.py) and `heron serve` beside it, on this
session's second pair of ports. Package scope: both stop when this folder's tests end."""

from __future__ import annotations

import sys
from collections.abc import Callable

import epics
import pytest
import yaml
from ca_helpers import ServerProcess, serve_argv, wait_for_pv

from service.ca_server import free_port

PREFIX = "EB:"
QUADS = ["QUAD:IN20:361:BCTRL", "QUAD:IN20:371:BCTRL", "QUAD:IN20:425:BCTRL"]
OPERATOR = {QUADS[0]: -2.5, QUADS[1]: 2.4, QUADS[2]: -1.9}  # where the "operator" leaves the machine
DRIVE_LIMITS = {QUADS[0]: (-4.318, -1.08), QUADS[1]: (1.091, 4.31), QUADS[2]: (-7.5598, -1.08076)}
XRMS_ALARM = (1000.0, 2200.0)  # OTRS:IN20:571:XRMS: MINOR above 1000 µm, MAJOR above 2200
CORNER = {QUADS[0]: -4.0, QUADS[1]: 1.5, QUADS[2]: -3.5}  # XRMS 2361 µm on the served model: MAJOR

RUN = {
    "variables": [
        {"name": QUADS[0], "unit": "kG", "low": -4.0, "high": -2.0, "atol": 0.01, "rtol": 0.0, "max_travel": 1.5},
        {"name": QUADS[1], "unit": "kG", "low": 1.5, "high": 3.5, "atol": 0.01, "rtol": 0.0, "max_travel": 1.5},
        {"name": QUADS[2], "unit": "kG", "low": -3.5, "high": -1.2, "atol": 0.01, "rtol": 0.0, "max_travel": 1.5},
    ],
    "objective": {"name": "total_size", "unit": "um", "pvs": {"sx": "OTRS:IN20:571:XRMS", "sy": "OTRS:IN20:571:YRMS"},
                  "expression": "sqrt(sx**2 + sy**2) + abs(sx - sy)", "direction": "minimize", "max_retries": 100},
    "initial": {"kind": "fixed", "points": [{QUADS[0]: -3.0, QUADS[1]: 1.6, QUADS[2]: -2.0},
                                            {QUADS[0]: -2.2, QUADS[1]: 3.4, QUADS[2]: -1.4}]},
    "steps": 2,
    "end_action": "restore",
    "settle": {"timeout": 10.0, "poll": 0.02},
    "restore_timeout": 5.0,
}


def _env(ca_ports, port: int) -> dict[str, str]:
    return {**ca_ports.server_env(port), "EPICS_PVAS_SERVER_PORT": str(free_port())}  # its PV Access server's own


def over_pva(config: dict) -> dict:
    """The same run with every PV named pva:// (the readbacks follow their setpoints by Heron's naming)."""
    return {**config, "variables": [{**v, "setpoint": "pva://" + v["name"]} for v in config["variables"]],
            "objective": {**config["objective"],
                          "pvs": {k: "pva://" + pv for k, pv in config["objective"]["pvs"].items()}}}


@pytest.fixture(scope="package")
def configs(tmp_path_factory):
    """Each run config twice: over Channel Access (NAME) and over PV Access (NAME-pva)."""
    folder = tmp_path_factory.mktemp("configs")
    slow = {**RUN, "settle": {**RUN["settle"], "delay": 1.5}}  # a window after each write
    wide = {**RUN, "variables": [{**RUN["variables"][0], "low": -5.0}, *RUN["variables"][1:]]}
    runs = {"run": RUN, "long": {**RUN, "steps": 200}, "slow": slow, "wide": wide,
            "alarm": {**RUN, "initial": {"kind": "fixed", "points": [CORNER]}}}
    for name, config in runs.items():
        (folder / f"{name}.yaml").write_text(yaml.safe_dump(config))
        (folder / f"{name}-pva.yaml").write_text(yaml.safe_dump(over_pva(config)))
    mixed = {**RUN, "variables": [{**RUN["variables"][0], "setpoint": "pva://" + QUADS[0]}, *RUN["variables"][1:]],
             "objective": {**RUN["objective"], "pvs": {"sx": "pva://OTRS:IN20:571:XRMS", "sy": "ca://OTRS:IN20:571:YRMS"}}}
    (folder / "mixed.yaml").write_text(yaml.safe_dump(mixed))
    return folder


@pytest.fixture(params=["ca", "pva"])
def over(request) -> Callable[[str], str]:
    """The name of a run config over the protocol of this test's parameter."""
    return (lambda name: name) if request.param == "ca" else (lambda name: f"{name}-pva")


@pytest.fixture(scope="package")
def ioc(ca_ports):
    alarm = f"OTRS:IN20:571:XRMS={XRMS_ALARM[0]},{XRMS_ALARM[1]}"
    argv = [sys.executable, "-m", "tests.epics_base_ioc", "--machine", "injector", "--slew", "5", "--alarm", alarm]
    with ServerProcess(argv, _env(ca_ports, ca_ports.ioc_aux), ready_pv="OTRS:IN20:571:XRMS") as server:
        yield server


@pytest.fixture(scope="package")
def store_path(tmp_path_factory):
    return tmp_path_factory.mktemp("store") / "runs.sqlite"


@pytest.fixture(scope="package")
def daemon(ca_ports, ioc, configs, store_path):
    argv = serve_argv(PREFIX, configs, store_path)
    with ServerProcess(argv, ca_ports.server_env(ca_ports.daemon_aux), ready_pv=PREFIX + "HEARTBEAT") as server:
        yield server


@pytest.fixture
def machine(ioc, daemon):
    """The IOC at its drive limits and the operator's setting; the daemon idle, nothing unrestored."""
    for server in (ioc, daemon):
        if not server.alive:
            server.start()
    assert wait_state({"IDLE", "DONE", "FAULT"}, timeout=60)
    names = [*OPERATOR, *(q.replace("BCTRL", "BACT") for q in QUADS)]
    assert all(wait_for_pv(n, timeout=90) for n in names), "the IOC's PVs did not connect"
    for pv, (low, high) in DRIVE_LIMITS.items():
        assert epics.caput(pv + ".DRVL", low, wait=True) == 1 and epics.caput(pv + ".DRVH", high, wait=True) == 1
    for pv, v in OPERATOR.items():
        assert epics.caput(pv, v, wait=True, timeout=20) == 1, pv
    settle()
    if get("UNRESTORED"):
        command("RESTORE")
        assert wait_state({"IDLE", "DONE"}, timeout=60) and not get("UNRESTORED"), msg()
        settle()
    return ioc


def settle(timeout: float = 10.0) -> None:
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pairs = [(epics.caget(q.replace("BCTRL", "BACT"), use_monitor=False), epics.caget(q, use_monitor=False))
                 for q in QUADS]
        if all(rb is not None and sp is not None and abs(rb - sp) < 0.01 for rb, sp in pairs):
            return  # (None: a channel not connected again yet, after an IOC restart)
        time.sleep(0.05)
    raise AssertionError("the IOC's readbacks did not settle")


def get(name: str, **kw):
    return epics.caget(PREFIX + name, use_monitor=False, timeout=5, **kw)


def msg() -> str:
    return get("MSG.VAL$", as_string=True, count=256) or ""


def command(cmd: str, config: str | None = None) -> int:
    """Write CMD; how much CMD_SEQ advanced (0: refused, the reason in MSG)."""
    before = get("CMD_SEQ")
    if config is not None:
        assert epics.caput(PREFIX + "CONFIG", config, wait=True, timeout=5) == 1
    epics.caput(PREFIX + "CMD", cmd, wait=True, timeout=60)  # a refusal answers the put with an error
    return get("CMD_SEQ") - before


def wait_state(states: set[str], timeout: float = 90.0) -> str | None:
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            now = get("STATE", as_string=True)
        except Exception:  # noqa: BLE001 - the daemon may be restarting
            now = None
        if now in states:
            return now
        time.sleep(0.05)
    return None
