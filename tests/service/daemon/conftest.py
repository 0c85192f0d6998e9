"""The simulated injector IOC and `heron serve` as two processes on this session's ports.

Package scope: both stop when this folder's tests end, freeing the ports for other folders.
"""

from __future__ import annotations

import time

import epics
import pytest
import yaml
from ca_helpers import ServerProcess, serve_argv, sim_ioc_argv, wait_for_pv

from ioc_sim.control import SimControl
from ioc_sim.server import SimControlGroup

PREFIX = "HT:"
QUADS = ["QUAD:IN20:361:BCTRL", "QUAD:IN20:371:BCTRL", "QUAD:IN20:425:BCTRL"]
# Where the "operator" leaves the machine before each test (inside the IOC's limits, off its defaults).
OPERATOR = {"QUAD:IN20:361:BCTRL": -2.5, "QUAD:IN20:371:BCTRL": 2.4, "QUAD:IN20:425:BCTRL": -1.9}

SMALL = {
    "variables": [
        {"name": QUADS[0], "unit": "kG", "low": -4.0, "high": -2.0, "atol": 0.01, "rtol": 0.0, "max_travel": 1.5},
        {"name": QUADS[1], "unit": "kG", "low": 1.5, "high": 3.5, "atol": 0.01, "rtol": 0.0, "max_travel": 1.5},
        {"name": QUADS[2], "unit": "kG", "low": -3.5, "high": -1.2, "atol": 0.01, "rtol": 0.0, "max_travel": 1.5},
    ],
    "objective": {
        "name": "total_size",
        "unit": "um",
        "pvs": {"sx": "OTRS:IN20:571:XRMS", "sy": "OTRS:IN20:571:YRMS"},
        "expression": "sqrt(sx**2 + sy**2) + abs(sx - sy)",
        "direction": "minimize",
        "shots": 1,
        "max_retries": 100,  # 5 s of unusable samples in a row (retried every 0.05 s)
    },
    "initial": {"kind": "fixed", "points": [
        {QUADS[0]: -3.9, QUADS[1]: 1.6, QUADS[2]: -3.4},
        {QUADS[0]: -2.1, QUADS[1]: 3.4, QUADS[2]: -1.3},
    ]},
    "steps": 5,
    "end_action": "restore",
    "settle": {"timeout": 10.0, "poll": 0.02},
    "restore_timeout": 60.0,
}


@pytest.fixture(scope="package")
def configs(tmp_path_factory):
    folder = tmp_path_factory.mktemp("configs")
    (folder / "small.yaml").write_text(yaml.safe_dump(SMALL))
    (folder / "long.yaml").write_text(yaml.safe_dump({**SMALL, "steps": 200}))
    broken = {**SMALL, "steps": "many", "variables": [{**SMALL["variables"][0], "low": 5.0}]}
    (folder / "broken.yaml").write_text(yaml.safe_dump(broken))
    return folder


@pytest.fixture(scope="package")
def ioc(ca_ports):
    argv = sim_ioc_argv("injector", "--slew", "5.0", "--readback-noise", "1e-5", "--noise", "0.002")
    with ServerProcess(argv, ca_ports.server_env(ca_ports.ioc), ready_pv="SIM:INJECTOR:TICK") as server:
        yield server


@pytest.fixture(scope="package")
def store_path(tmp_path_factory):
    return tmp_path_factory.mktemp("store") / "runs.sqlite"


@pytest.fixture(scope="package")
def daemon(ca_ports, ioc, configs, store_path):
    argv = serve_argv(PREFIX, configs, store_path)
    with ServerProcess(argv, ca_ports.server_env(ca_ports.daemon), ready_pv=PREFIX + "HEARTBEAT") as server:
        yield server


@pytest.fixture
def machine(ioc, daemon):
    """The IOC reset and set to the operator's values; the daemon idle."""
    if not ioc.alive:
        ioc.start()
    if not daemon.alive:
        daemon.start()
    wait_state({"IDLE", "DONE", "FAULT"}, timeout=60)
    sim = SimControl("injector")
    # This test process searched for these names on the same port when tests/ioc_sim's IOC served them;
    # a channel disconnected since then is searched for on libca's back-off, and in the whole suite the
    # package's first test found this IOC only after more than 20 s (alone, at once): wait for them,
    # the IOC's controls first (every one: a fault put on a channel not yet found again read None).
    names = [*SimControlGroup(prefix=sim.base).pvdb, *OPERATOR, *(q.replace("BCTRL", "BACT") for q in QUADS)]
    missing = [n for n in names if not wait_for_pv(n, timeout=90)]
    assert not missing, f"the IOC's PVs did not connect: {missing}"
    sim.reset()
    for pv, v in OPERATOR.items():
        assert epics.caput(pv, v, wait=True, timeout=20) == 1, pv
    settle_readbacks()
    return sim


def settle_readbacks(timeout=10.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if all(
            abs(epics.caget(q.replace("BCTRL", "BACT"), use_monitor=False) - epics.caget(q, use_monitor=False)) < 0.01
            for q in QUADS
        ):
            return
        time.sleep(0.05)
    raise AssertionError("IOC readbacks did not settle")


def get(name, prefix=PREFIX, **kw):
    return epics.caget(prefix + name, use_monitor=False, timeout=5, **kw)


def state(prefix=PREFIX) -> str:
    return get("STATE", prefix, as_string=True)


def msg(prefix=PREFIX) -> str:
    # MSG itself reads as its first 40 characters (DBR_STRING); MSG.VAL$ is the whole line as a char array.
    # Ask for its full length: pyepics asks again for the length of the last value it got, and a longer
    # line would come back cut.
    return get("MSG.VAL$", prefix, as_string=True, count=256) or ""


def command(cmd: str, config: str | None = None) -> int:
    """Write CMD; return how much CMD_SEQ advanced (0: refused, the reason is in MSG).

    The put completes once the command is decided (a START after its run's checks), hence the timeout.
    """
    before = get("CMD_SEQ")
    if config is not None:
        assert epics.caput(PREFIX + "CONFIG", config, wait=True, timeout=5) == 1
    assert epics.caput(PREFIX + "CMD", cmd, wait=True, timeout=60) == 1  # 1 even when refused: check CMD_SEQ
    return get("CMD_SEQ") - before


def wait_state(states, timeout=90.0, poll=0.05, prefix=PREFIX) -> str:
    t0 = time.monotonic()
    last = None
    while time.monotonic() - t0 < timeout:
        try:
            last = state(prefix)
        except Exception:  # noqa: BLE001 - the daemon may be restarting
            last = None
        if last in states:
            return last
        time.sleep(poll)
    raise AssertionError(f"STATE {last} ({msg(prefix) if last else 'no answer'}) never became one of {states}")


def setpoints() -> dict[str, float]:
    return {q: epics.caget(q, use_monitor=False, timeout=5) for q in QUADS}
