"""Who may command the daemon, over real CA on loopback: a second daemon (prefix HA:) on its own port.

Clients assert their host and user names with tests/ca_helpers.NamedClient; pyepics (libca, as a
control-room screen) asserts this host's name and the test's user.
"""

import getpass
import json
import socket
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import caproto as ca
import epics
import pytest
import yaml
from ca_helpers import NamedClient, ServerProcess

from service.daemon.access import COMMAND_PVS
from service.store import RunStore
from tests.service.daemon.conftest import OPERATOR, SMALL, setpoints

pytestmark = pytest.mark.timeout(240)

P = "HA:"
RW = ca.AccessRights.READ | ca.AccessRights.WRITE
PUTS = {"CONFIG": "small", "CMD": "START", "TARGET_RUN": "x", "SEED_RUN": "x", "DRY_RUN": 1}
ACF = """
# Operators start runs from the control room; the safety officer may also set DRY_RUN there.
UAG(ops) {alice}
UAG(safety) {bob}
HAG(cr) {opi1}
ASG(DEFAULT) {
    RULE(1, WRITE) { UAG(ops) HAG(cr) }
}
ASG(DRY_RUN) {
    RULE(1, READ)
    RULE(1, WRITE, TRAPWRITE) { UAG(ops, safety) HAG(cr) }
}
"""


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("access")
    (folder / "configs").mkdir()
    (folder / "configs" / "small.yaml").write_text(yaml.safe_dump(SMALL))
    (folder / "configs" / "nomodel.yaml").write_text(yaml.safe_dump({**SMALL, "prior": {"model": "missing.yaml"}}))
    (folder / "heron.acf").write_text(ACF)
    return folder


@contextmanager
def aux_daemon(ca_ports, folder: Path, *args: str, unset: tuple[str, ...] = ()):
    env = {k: v for k, v in ca_ports.server_env(ca_ports.daemon_aux).items() if k not in unset}
    argv = [sys.executable, "-m", "service.cli", "--log-json", "serve", "--prefix", P, "--configs",
            str(folder / "configs"), "--store", str(folder / "runs.sqlite"), *args]
    with ServerProcess(argv, env, ready_pv=P + "HEARTBEAT") as server:
        yield server


def events(server: ServerProcess) -> list[dict]:
    """The daemon's log so far (read it while the server runs: a clean stop deletes it)."""
    return [json.loads(line) for line in server.log_path.read_text().splitlines() if line.startswith("{")]


def get(name: str, **kw):
    # 15 s: on a loaded box (a campaign beside the suite) a get after the refused-write loops took over 5
    return epics.caget(P + name, use_monitor=False, timeout=15, **kw)


def message() -> str:
    """MSG in full (see conftest.msg)."""
    return get("MSG.VAL$", as_string=True, count=256)


def listening(port: int) -> dict[str, set[str]]:
    """The local addresses bound to ``port`` in this network namespace, per /proc/net table."""
    found: dict[str, set[str]] = {}
    for table in ("tcp", "udp", "tcp6", "udp6"):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            local, state = line.split()[1], line.split()[3]
            address, hex_port = local.rsplit(":", 1)
            if int(hex_port, 16) == port and (table.startswith("udp") or state == "0A"):  # 0A: LISTEN
                found.setdefault(table, set()).add(_ip(address))
    return found


def _ip(hex_address: str) -> str:
    raw = bytes.fromhex(hex_address)
    if len(raw) == 4:
        return socket.inet_ntop(socket.AF_INET, raw[::-1])  # little-endian on x86 and arm
    return socket.inet_ntop(socket.AF_INET6, b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4)))


def test_the_socket_table_reader_sees_a_wildcard_listener():
    with socket.socket() as s:
        s.bind(("0.0.0.0", 0))
        s.listen()
        assert listening(s.getsockname()[1]) == {"tcp": {"0.0.0.0"}}


def test_default_serves_on_loopback_and_lets_only_this_host_write(ioc, ca_ports, folder):
    with aux_daemon(ca_ports, folder, unset=("EPICS_CAS_INTF_ADDR_LIST",)) as daemon:
        assert listening(ca_ports.daemon_aux) == {"tcp": {"127.0.0.1"}, "udp": {"127.0.0.1"}}
        with NamedClient(ca_ports.daemon_aux, host="far-away-host", user=getpass.getuser()) as far:
            assert {pv: far.access(P + pv) for pv in COMMAND_PVS} == dict.fromkeys(COMMAND_PVS, ca.AccessRights.READ)
            assert far.refused(P + "CONFIG", "small")
        assert get("CONFIG") == ""
        # a START's put completes when it is decided (up to DECISION_WAIT_S), so the client waits as long
        with NamedClient(ca_ports.daemon_aux, host=socket.gethostname(), user="anyone", timeout=40) as here:
            assert {pv: here.access(P + pv) for pv in COMMAND_PVS} == dict.fromkeys(COMMAND_PVS, RW)
            assert here.access(P + "STATE") == ca.AccessRights.READ
            assert not here.refused(P + "CONFIG", "nope")
            assert not here.refused(P + "CMD", "START")
            # MSG names the config and never the configs folder's path
            msg = message()
            assert "no run config 'nope' in the configs folder" in msg and str(folder) not in msg, msg
            here.put(P + "CONFIG", "nomodel")
            here.put(P + "CMD", "START")
            t0 = time.monotonic()
            while "missing.yaml" not in (msg := message()) and time.monotonic() - t0 < 30:
                time.sleep(0.1)
            assert "START refused" in msg and "missing.yaml" in msg and "/" not in msg, msg
        # pyepics asserts this host's name: a screen on this host may write
        assert epics.caput(P + "CONFIG", "small", wait=True, timeout=5) == 1 and get("CONFIG") == "small"
        log = events(daemon)
    assert [e["rules"] for e in log if e["event"] == "access"] == ["default: writes from this host only"]
    refused = [e for e in log if e["event"] == "write refused"]
    assert [(e["pv"], e["host"], e["user"]) for e in refused] == [(P + "CONFIG", "far-away-host", getpass.getuser())]


def test_access_file_lets_its_operators_start_and_nobody_else_move_anything(machine, ca_ports, folder):
    with aux_daemon(ca_ports, folder, "--access", str(folder / "heron.acf")) as daemon:
        seq, n_runs = get("CMD_SEQ"), len(RunStore(folder / "runs.sqlite").runs())
        for host, user in [("opi1", "mallory"), ("opi2", "alice"), ("far-away-host", "mallory")]:
            with NamedClient(ca_ports.daemon_aux, host=host, user=user) as client:
                for pv, value in PUTS.items():
                    assert client.access(P + pv) == ca.AccessRights.READ, (host, user, pv)
                    assert client.refused(P + pv, value), (host, user, pv)
        time.sleep(0.5)  # a command that got through would show within the 10 Hz publishing period
        assert get("CMD_SEQ") == seq and get("STATE", as_string=True) == "IDLE"
        assert get("CONFIG") == get("TARGET_RUN") == get("SEED_RUN") == "" and get("DRY_RUN") == 0
        assert len(RunStore(folder / "runs.sqlite").runs()) == n_runs and setpoints() == OPERATOR
        # pyepics (libca, as a screen on this host) sees no write access and refuses the put itself
        with pytest.raises(epics.ca.CASeverityException, match="Write access denied"):
            epics.caput(P + "CMD", "START", wait=True, timeout=5)
        with NamedClient(ca_ports.daemon_aux, host="OPI1", user="bob") as bob:  # host names ignore case
            assert bob.access(P + "DRY_RUN") == RW and bob.access(P + "CMD") == ca.AccessRights.READ
        # a START's put completes when it is decided (up to DECISION_WAIT_S), so the client waits as long
        with NamedClient(ca_ports.daemon_aux, host="opi1", user="alice", timeout=40) as alice:
            assert not alice.refused(P + "CONFIG", "small")
            assert not alice.refused(P + "CMD", "START")
            assert get("CMD_SEQ") == seq + 1, message()
            t0 = time.monotonic()
            while not get("RUN_ID") and time.monotonic() - t0 < 60:
                time.sleep(0.05)
            assert not alice.refused(P + "CMD", "ABORT")
        t0 = time.monotonic()
        while get("STATE", as_string=True) != "IDLE" and time.monotonic() - t0 < 60:
            time.sleep(0.05)
        assert "snapshot restored" in message() and setpoints() == OPERATOR
        log = events(daemon)
        assert "AccessDenied" not in daemon.log_tail(10**7)  # one JSON line per refusal, no caproto traceback
    refused = {(e["host"], e["user"], e["pv"]) for e in log if e["event"] == "write refused"}
    assert refused == {(h, u, P + pv) for h, u in [("opi1", "mallory"), ("opi2", "alice"), ("far-away-host", "mallory")]
                       for pv in PUTS}
    opened = {(e["host"], e["user"], e["pv"]) for e in log if e["event"] == "channel without write access"}
    assert (socket.gethostname(), getpass.getuser(), P + "CMD") in opened  # the screen's try, logged
    commands = [e for e in log if e["event"] == "command"]
    assert [(e["cmd"], e["host"], e["user"]) for e in commands] == [(c, "opi1", "alice") for c in ("START", "ABORT")]


def test_read_only_refuses_every_write_even_from_this_host(ioc, ca_ports, folder):
    with aux_daemon(ca_ports, folder, "--read-only", "--access", str(folder / "heron.acf")) as daemon:
        with NamedClient(ca_ports.daemon_aux, host=socket.gethostname(), user="alice") as here:
            for pv, value in PUTS.items():
                assert here.access(P + pv) == ca.AccessRights.READ
                assert here.refused(P + pv, value)
        with NamedClient(ca_ports.daemon_aux, host="opi1", user="alice") as alice:
            assert {pv: alice.access(P + pv) for pv in COMMAND_PVS} == dict.fromkeys(COMMAND_PVS, ca.AccessRights.READ)
        assert get("CONFIG") == "" and get("CMD_SEQ") == 0
        assert [e["rules"] for e in events(daemon) if e["event"] == "access"] == ["read-only: every PV refuses writes"]
