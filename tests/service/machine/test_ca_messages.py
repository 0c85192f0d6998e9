"""libca's own messages: the repeater it registers with answers it, and what it prints becomes whole log lines."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading

import caproto
import pytest
from epics import ca
from structlog.testing import capture_logs

from service.ca_server import free_port
from service.machine import repeater
from service.machine.epics import EpicsMachine

ECA_NOWTACCESS = 47 << 3  # caerr.h: DEFMSG(CA_K_WARNING, 47), a warning, so libca prints it and goes on


@pytest.fixture
def repeater_port(monkeypatch) -> int:
    port = free_port()
    monkeypatch.setenv("EPICS_CA_REPEATER_PORT", str(port))
    sock = repeater.bind("127.0.0.1")
    assert sock is not None
    threading.Thread(target=repeater.serve, args=(sock,), daemon=True).start()
    return port


def _client() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    return sock


def test_a_zero_length_registration_is_confirmed_as_libca_expects(repeater_port):
    # libca registers with an empty datagram; caproto's repeater never confirmed one
    broadcaster = caproto.Broadcaster(our_role=caproto.CLIENT)
    with _client() as client:
        client.sendto(b"", ("127.0.0.1", repeater_port))
        data, address = client.recvfrom(1024)
    (confirm,) = broadcaster.recv(data, address)
    assert isinstance(confirm, caproto.RepeaterConfirmResponse)


def test_a_beacon_reaches_every_client_with_its_servers_address(repeater_port):
    broadcaster = caproto.Broadcaster(our_role=caproto.CLIENT)
    with _client() as first, _client() as second, _client() as server:
        for client in (first, second):
            client.sendto(b"", ("127.0.0.1", repeater_port))
            client.recvfrom(1024)  # the confirmation
        server.sendto(bytes(caproto.Beacon(13, 5064, 7, "0.0.0.0")), ("127.0.0.1", repeater_port))
        for client in (first, second):
            (beacon,) = broadcaster.recv(*client.recvfrom(1024))
            assert isinstance(beacon, caproto.Beacon)
            assert (beacon.server_port, beacon.beacon_id, beacon.address) == (5064, 7, "127.0.0.1")


def test_libca_messages_are_logged_whole_with_their_arguments():
    EpicsMachine()  # routes libca's messages
    with capture_logs() as logs:
        ca.libca.ca_signal_formated(ECA_NOWTACCESS, b"heron.c", 7, b"chan=%s count=%d", b"Q1:BCTRL", 3)
    lines = [entry["message"] for entry in logs if entry["event"] == "ca message"]
    assert 'Warning: "Write access denied"' in lines
    assert 'Context: "chan=Q1:BCTRL count=3"' in lines
    assert "Source File: heron.c line 7" in lines
    assert not any("%" in line for line in lines)


_LIBCA_FOR_A_MINUTE = """
import time
from epics import ca
ca.initialize_libca()
time.sleep(65)  # libca says it could not reach the repeater after 50 tries, one a second
"""


@pytest.mark.slow
def test_libca_never_says_it_cannot_contact_the_repeater(repeater_port):
    env = {"EPICS_CA_REPEATER_PORT": str(repeater_port), "EPICS_CA_ADDR_LIST": "127.0.0.1",
           "EPICS_CA_AUTO_ADDR_LIST": "NO", "PATH": ""}  # no caRepeater executable for libca to start
    done = subprocess.run([sys.executable, "-c", _LIBCA_FOR_A_MINUTE], env=env, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert "unable to contact CA repeater" not in done.stderr
    assert "couldn't be located" not in done.stderr
