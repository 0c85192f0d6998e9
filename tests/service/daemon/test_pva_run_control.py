"""The run-control PVs over PV Access (`heron serve --protocols ca,pva`): p4p's client reads each with its
alarm, timestamp and display metadata, starts a run by a PVA put, follows it in the EVALUATIONS table,
and a client the access rules refuse is refused over PVA as over CA.

The daemon tunes its own simulated injector (`--machine sim:injector`): this is about the daemon's PVs.
"""

from __future__ import annotations

import getpass
import time

import epics
import pytest
import yaml
from ca_helpers import ServerProcess, serve_argv

from service.ca_server import free_port
from tests.service.daemon.conftest import SMALL

p4p_client = pytest.importorskip("p4p.client.thread")
pytestmark = pytest.mark.timeout(240)
PREFIX = "PVA:"


def serve(ca_ports, tmp_path, *extra: str) -> ServerProcess:
    configs = tmp_path / "configs"
    configs.mkdir(exist_ok=True)
    (configs / "small.yaml").write_text(yaml.safe_dump({**SMALL, "steps": 2}))
    argv = serve_argv(PREFIX, configs, tmp_path / "runs.sqlite", "--protocols", "ca,pva", "--machine", "sim:injector",
                      "--engine", "inline", *extra)
    env = {**ca_ports.server_env(ca_ports.daemon_aux), "EPICS_PVAS_SERVER_PORT": str(free_port())}
    return ServerProcess(argv, env, ready_pv=PREFIX + "HEARTBEAT").start()


def wait_for(ctx, name: str, predicate, timeout: float = 90.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = ctx.get(name, timeout=5)
        if predicate(value):
            return value
        time.sleep(0.1)
    raise AssertionError(f"{name}: {value!r} after {timeout} s")


def test_every_run_control_pv_over_pva_with_metadata_a_run_and_its_table(ca_ports, tmp_path):
    server = serve(ca_ports, tmp_path)
    ctx = p4p_client.Context("pva", nt=False)
    try:
        names = [n for n in epics.caget(PREFIX + "CONFIGS", timeout=10) or []]
        assert names == ["small"]  # CA serves as before
        t0 = time.monotonic()
        state = ctx.get(PREFIX + "STATE", timeout=10)
        assert state.value.choices[state.value.index] == "IDLE" and state.alarm.severity == 0
        assert abs(state.timeStamp.secondsPastEpoch - time.time()) < 3600 * 24 * 365
        obj = ctx.get(PREFIX + "STEP_TIME", timeout=5)
        assert obj.display.units == "s" and obj.display.description == "engine time of the last suggestion"
        assert ctx.get(PREFIX + "CONFIGS", timeout=5).value == ["small"]
        assert isinstance(ctx.get(PREFIX + "MSG", timeout=5).value, str)
        ctx.put(PREFIX + "CONFIG", "small", wait=True, timeout=10)
        ctx.put(PREFIX + "CMD", {"value.index": list(ctx.get(PREFIX + "CMD").value.choices).index("START")},
                wait=True, timeout=120)
        wait_for(ctx, PREFIX + "STATE", lambda v: v.value.choices[v.value.index] == "DONE")
        table = wait_for(ctx, PREFIX + "EVALUATIONS", lambda v: len(v.value.eval) == 2 + 2)
        assert list(table.labels[:6]) == ["eval", "obj", "obj_best", "prior_w", "prior_r", "prior_mae"]
        assert list(table.labels[6:]) == [v["name"] for v in SMALL["variables"]]
        assert list(table.value.eval) == [1, 2, 3, 4]
        assert list(table.value.obj_best) == sorted(table.value.obj_best, reverse=True)  # minimized
        assert ctx.get(PREFIX + "EVAL").value == 4 == epics.caget(PREFIX + "EVAL", timeout=5)
        print(f"PVA: every check in {time.monotonic() - t0:.1f} s")
    finally:
        ctx.close()
        server.stop()


def test_a_client_the_rules_refuse_is_refused_over_pva_as_over_ca(ca_ports, tmp_path):
    rules = tmp_path / "heron.acf"
    rules.write_text("UAG(ops) {someone_else}\nASG(DEFAULT) { RULE(1, WRITE) { UAG(ops) } }\n")
    server = serve(ca_ports, tmp_path, "--access", str(rules))
    ctx = p4p_client.Context("pva", nt=False)
    try:
        with pytest.raises(RuntimeError, match=f"no write access for {getpass.getuser()}"):
            ctx.put(PREFIX + "CONFIG", "small", wait=True, timeout=10)
        assert ctx.get(PREFIX + "CONFIG", timeout=5).value == ""
        with pytest.raises(epics.ca.CASeverityException, match="Write access denied"):  # and over CA
            epics.caput(PREFIX + "CONFIG", "small", wait=True, timeout=10)
        assert epics.caget(PREFIX + "CONFIG", timeout=5) == ""
    finally:
        ctx.close()
        server.stop()
