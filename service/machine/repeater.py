"""A CA repeater that libca accepts, as EPICS base's caRepeater behaves.

libca registers with the host's repeater by a zero-length datagram and waits for a confirmation;
caproto's repeater confirms only a full REPEATER_REGISTER message, so libca kept retrying and, after
50 tries, said "unable to contact CA repeater" although beacons did reach it. This one confirms both,
stamps a beacon that carries no server address with its sender's, and fans every other datagram out
to the registered clients but its sender. A client leaves when a send to it fails (its port closed).
"""

from __future__ import annotations

import socket
import struct

import caproto
import structlog

log = structlog.get_logger(__name__)

_HEADER = struct.Struct("!HHHHII")  # command, payload size, data type, count, parameter 1, parameter 2
_REGISTER, _BEACON = caproto.RepeaterRegisterRequest.ID, caproto.Beacon.ID


def port() -> int:
    """The repeater port libca uses (EPICS_CA_REPEATER_PORT, 5065 unless set)."""
    return int(caproto.get_environment_variables()["EPICS_CA_REPEATER_PORT"])


def bind(host: str) -> socket.socket | None:
    """The repeater's socket on `host`; None if a repeater already holds the port on this host."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port()))
    except OSError:
        sock.close()
        return None
    return sock


def serve(sock: socket.socket) -> None:
    """Repeat on a bound socket until the process ends."""
    clients: dict[tuple[str, int], socket.socket] = {}  # connected, so that a closed port shows as an error
    while True:
        datagram, sender = sock.recvfrom(65536)
        if not datagram:
            _register(sock, clients, sender)
            continue
        if len(datagram) < _HEADER.size:
            continue  # not a CA message
        command, *fields, server = _HEADER.unpack_from(datagram)
        if command == _REGISTER:
            _register(sock, clients, sender)
            continue
        if command == _BEACON and server == 0:
            stamped = struct.unpack("!I", socket.inet_aton(sender[0]))[0]
            datagram = _HEADER.pack(command, *fields, stamped) + datagram[_HEADER.size:]
        for address, client in list(clients.items()):
            if address == sender:
                continue
            try:
                client.send(datagram)
            except OSError:
                client.close()
                del clients[address]


def _register(sock: socket.socket, clients: dict[tuple[str, int], socket.socket], sender: tuple[str, int]) -> None:
    if sender not in clients:
        client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        client.connect(sender)
        clients[sender] = client
        log.debug("ca repeater client", address=f"{sender[0]}:{sender[1]}")
    sock.sendto(bytes(caproto.RepeaterConfirmResponse(sender[0])), sender)
