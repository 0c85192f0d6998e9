"""The deployment files agree with the daemon they deploy."""

import configparser
import ipaddress
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

from service.daemon import access

DEPLOY = Path(__file__).parents[3] / "deploy"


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


SYSTEMD = DEPLOY / "systemd"
CONTAINER = DEPLOY / "container"


def _tool(name: str) -> str:
    path = shutil.which(name)
    assert path, f"{name} is missing: install systemd (apt-get install systemd); .ci/run does"
    return path


def _unit() -> configparser.SectionProxy:
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.optionxform = str  # systemd keys are case-sensitive
    unit.read(SYSTEMD / "heron.service")
    return unit["Service"]


def env_file() -> dict[str, str]:
    lines = (SYSTEMD / "heron.env").read_text().splitlines()
    return dict(line.split("=", 1) for line in lines if "=" in line and not line.startswith("#"))


def test_systemd_unit_verifies(tmp_path):
    # As shipped, the only complaint may be that ExecStart's binary (/opt/heron/.venv/bin/heron) is not installed here.
    shipped = subprocess.run([_tool("systemd-analyze"), "verify", str(SYSTEMD / "heron.service")],
                             check=False, capture_output=True, text=True, timeout=60)
    complaints = {line for line in (shipped.stdout + shipped.stderr).splitlines() if line.strip()}
    missing = "heron.service: Command /opt/heron/.venv/bin/heron is not executable: No such file or directory"
    assert complaints <= {missing}, complaints
    # The same unit with ExecStart pointing at a binary that exists verifies clean.
    text = (SYSTEMD / "heron.service").read_text().replace("/opt/heron/.venv/bin/heron", sys.executable)
    (tmp_path / "heron.service").write_text(text)
    copy = subprocess.run([_tool("systemd-analyze"), "verify", str(tmp_path / "heron.service")],
                          check=False, capture_output=True, text=True, timeout=60)
    assert copy.returncode == 0 and not (copy.stdout + copy.stderr).strip(), copy.stdout + copy.stderr


def test_systemd_unit_is_rated_ok_or_better_by_systemd_analyze_security():
    out = subprocess.run([_tool("systemd-analyze"), "security", "--offline=yes", str(SYSTEMD / "heron.service")],
                         check=False, capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for heron\.service: ([\d.]+) (\w+)", out.stdout)
    assert m, out.stdout + out.stderr
    assert m.group(2) in ("SAFE", "OK"), m.group(0)
    print(m.group(0))


def test_a_stop_never_cuts_a_restore_short():
    from service.config import RunConfig
    from service.daemon.cli import SHUTDOWN_WAIT_S

    assert SHUTDOWN_WAIT_S >= RunConfig.model_fields["restore_timeout"].default
    stop = _unit()["TimeoutStopSec"]
    assert stop.isdigit() and int(stop) > SHUTDOWN_WAIT_S, stop
    timeouts = re.findall(r"--stop-timeout (\d+)", (CONTAINER / "Containerfile").read_text())
    assert timeouts and all(int(t) > SHUTDOWN_WAIT_S for t in timeouts)


def test_the_service_user_comes_from_sysusers(tmp_path):
    (tmp_path / "etc").mkdir()
    subprocess.run([_tool("systemd-sysusers"), f"--root={tmp_path}", str(SYSTEMD / "heron.sysusers")],
                   check=True, capture_output=True, timeout=60)
    user = next(line.split(":") for line in (tmp_path / "etc" / "passwd").read_text().splitlines()
                if line.startswith("heron:"))
    assert user[0] == _unit()["User"] and user[5] == "/var/lib/heron" and user[6] == "/usr/sbin/nologin"
    assert int(user[2]) != 0
    groups = (tmp_path / "etc" / "group").read_text().splitlines()
    assert any(line.startswith(_unit()["Group"] + ":") for line in groups)


def test_the_env_file_names_one_interface_and_the_access_file():
    env = env_file()
    interfaces = env["EPICS_CAS_INTF_ADDR_LIST"].split()
    assert interfaces and all(not ipaddress.ip_address(i).is_unspecified for i in interfaces), interfaces
    assert env["HERON_ACCESS"] == "/etc/heron/heron.acf"
    # the shipped example parses, and the unit's install notes put it where the env file says
    rules = access.load(SYSTEMD / "heron.acf")
    assert rules.may_write("CMD", "opi1", "operator1") and not rules.may_write("CMD", "opi1", "mallory")
    assert "deploy/systemd/heron.acf /etc/heron/" in (SYSTEMD / "heron.service").read_text()


def test_the_env_file_says_where_trusted_models_go_and_trusts_none_as_shipped():
    from service.daemon.cli import TRUSTED_ENV

    assert f"#{TRUSTED_ENV}=" in (SYSTEMD / "heron.env").read_text()  # documented, commented out
    assert TRUSTED_ENV not in env_file()


def containerfile() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) of the Containerfile, continuation lines joined, comments dropped."""
    text = re.sub(r"\\\n\s*", " ", (CONTAINER / "Containerfile").read_text())
    lines = [line.strip() for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")]
    return [tuple(line.split(None, 1)) for line in lines]


def test_containerfile_pins_its_base_runs_unprivileged_and_says_how_to_stop():
    instructions = containerfile()
    (base,) = [args for op, args in instructions if op == "FROM"]
    assert re.fullmatch(r"docker\.io/library/python:[\w.-]+@sha256:[0-9a-f]{64}", base), base
    (user,) = [args for op, args in instructions if op == "USER"]
    assert user.split(":")[0] not in ("root", "0")
    assert ("VOLUME", "/var/lib/heron") in instructions and ("STOPSIGNAL", "SIGINT") in instructions
    (health,) = [args for op, args in instructions if op == "HEALTHCHECK"]
    assert "healthcheck.py" in health
    notes = (CONTAINER / "Containerfile").read_text()
    assert "--format docker" in notes and "--read-only" in notes and "-v heron-data:/var/lib/heron" in notes


def test_containerfile_entrypoint_passes_extra_options_to_heron_serve(tmp_path):
    (entrypoint,) = [json.loads(args) for op, args in containerfile() if op == "ENTRYPOINT"]
    heron = tmp_path / "heron"  # the image's `heron` command, from this tree
    heron.write_text(f"#!/bin/sh\ncd {Path(__file__).parents[3]} && exec {sys.executable} -m service.cli \"$@\"\n")
    heron.chmod(0o755)
    env = {**os.environ, "PATH": f"{tmp_path}:{os.environ['PATH']}", "HERON_PREFIX": "X:", "HERON_STORE": "s.sqlite"}
    out = subprocess.run([*entrypoint, "--help"], check=False, capture_output=True, text=True, env=env, timeout=60)
    assert out.returncode == 0 and "--read-only" in out.stdout and "--access FILE" in out.stdout, out.stderr


def test_health_check_address_is_the_daemons_first_interface():
    sys.path.insert(0, str(CONTAINER))
    try:
        from healthcheck import daemon_address
    finally:
        sys.path.remove(str(CONTAINER))
    assert daemon_address({}) == "127.0.0.1:5064"
    assert daemon_address({"EPICS_CAS_INTF_ADDR_LIST": "0.0.0.0", "EPICS_CA_SERVER_PORT": "5070"}) == "127.0.0.1:5070"
    assert daemon_address({"EPICS_CAS_INTF_ADDR_LIST": "10.1.2.3 10.1.2.4"}) == "10.1.2.3:5064"
