"""The deployment files agree with the daemon they deploy."""

import configparser
import re
import xml.etree.ElementTree as ET
from pathlib import Path

from service.daemon.runner import Runner
from service.daemon.server import RunControl
from service.store import RunStore

DEPLOY = Path(__file__).parents[3] / "deploy"


def served_pvs(tmp_path) -> set[str]:
    runner = Runner(RunStore(tmp_path / "s.sqlite"), tmp_path, lambda: None)
    return {name.removeprefix("HERON:") for name in RunControl(prefix="HERON:", runner=runner).pvdb}


def test_operator_screen_uses_only_served_pvs_and_every_command(tmp_path):
    root = ET.parse(DEPLOY / "phoebus" / "heron.bob").getroot()
    used = {m.group(1) for e in root.iter() if e.text for m in re.finditer(r"\$\(P\)([A-Z_]+)", e.text)}
    served = served_pvs(tmp_path)
    assert used <= served, used - served
    assert {"STATE", "MSG", "CMD", "CONFIG", "OBJ_BEST", "PRIOR_W", "HEARTBEAT", "DRY_RUN"} <= used
    values = {v.text for v in root.iter("value")}
    assert values == {"START", "STOP", "ABORT", "RESUME", "RESTORE"}


def test_systemd_unit_is_notify_with_watchdog_sigint_and_restart():
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.read(DEPLOY / "systemd" / "heron.service")
    service = unit["Service"]
    assert service["Type"] == "notify" and int(service["WatchdogSec"]) >= 2
    assert service["KillSignal"] == "SIGINT" and service["Restart"] == "on-failure"
    env = service["EnvironmentFile"]
    assert Path(env).name == "heron.env"
    keys = {
        line.split("=")[0]
        for line in (DEPLOY / "systemd" / "heron.env").read_text().splitlines()
        if "=" in line and not line.startswith("#")
    }
    assert {"EPICS_CA_ADDR_LIST", "EPICS_CA_AUTO_ADDR_LIST", "EPICS_CA_SERVER_PORT", "HERON_PREFIX"} <= keys
