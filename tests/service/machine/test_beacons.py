"""The test session's CA set-up (tests/conftest.py) carries a server's beacons to its clients.

libca learns from a beacon that a server it lost is back, and searches at once. Without beacons, a
channel whose server was gone for minutes waits out libca's search backoff: 111 s after a 150 s outage
on loopback, where the suite, beside two busy processes, once lost a whole package to a fixture that
gave up after 120 s.
"""

from __future__ import annotations

import os
import socket
import sys
import time

import caproto as ca
from ca_helpers import ServerProcess


def test_a_servers_beacons_reach_a_client_registered_with_the_sessions_repeater(ca_ports):
    repeater = ("127.0.0.1", int(os.environ["EPICS_CA_REPEATER_PORT"]))
    broadcaster = ca.Broadcaster(our_role=ca.CLIENT)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(1.0)
        sock.sendto(broadcaster.send(ca.RepeaterRegisterRequest("127.0.0.1")), repeater)
        argv = [sys.executable, "-m", "caproto.ioc_examples.simple", "--prefix", "BEACONS:"]
        with ServerProcess(argv, ca_ports.server_env(ca_ports.ioc_aux), ready_pv="BEACONS:A"):
            seen: list = []
            deadline = time.monotonic() + 30  # the server's beacon period doubles from 0.02 s: seconds here
            while time.monotonic() < deadline and not _beacons_from(ca_ports.ioc_aux, seen):
                try:
                    data, address = sock.recvfrom(65536)
                except TimeoutError:
                    continue
                seen += broadcaster.recv(data, address)
    assert any(isinstance(m, ca.RepeaterConfirmResponse) for m in seen), "the session's repeater did not answer"
    assert _beacons_from(ca_ports.ioc_aux, seen), "no beacon came through"


def _beacons_from(port: int, messages: list) -> list:
    return [m for m in messages if isinstance(m, ca.Beacon) and m.server_port == port]
