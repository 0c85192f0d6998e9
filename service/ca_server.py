"""caproto's asyncio CA server with Nagle's algorithm off: what every Heron server runs on.

caproto creates its TCP sockets with ``proto=0``, and asyncio sets TCP_NODELAY only on sockets
whose proto is IPPROTO_TCP. With Nagle on, a response written while an earlier one is still
unacknowledged waits for the client's delayed ACK (~40 ms on Linux): a read of 21 PVs in flight at
once took 44 ms instead of 2 ms.

A CA client asserts its own host and user names; nothing authenticates them. The one claim a
server can check is "I am this host": a client connecting from another address that claims to be
this host (or names an IP address it does not connect from) is known by its address instead.
"""

from __future__ import annotations

import asyncio
import ipaddress
import socket
from collections.abc import Awaitable, Callable, Mapping, Sequence
from typing import Any

import caproto as ca
from caproto.asyncio.server import Context, VirtualCircuit


def this_host_names() -> frozenset[str]:
    """The names a client on this host asserts (libca and caproto send ``gethostname()``), lower case."""
    own = socket.gethostname().lower()
    return frozenset({"localhost", "localhost.localdomain", "127.0.0.1", "::1", own, own.split(".")[0]})


def believed_host(asserted: str | None, peer: str, ours: str) -> str:
    """The host name to judge a client by: its own claim, unless the claim is one we can see is false.

    ``peer`` is the client's address and ``ours`` the address it connected to; a client is on this
    host when it connects over loopback or from the address it connected to.
    """
    local = is_loopback(peer) or peer == ours
    if asserted is None:
        return peer
    if local:
        return asserted
    if asserted.lower() in this_host_names() or (_is_ip(asserted) and asserted != peer):
        return peer
    return asserted


def _is_ip(text: str) -> bool:
    try:
        ipaddress.ip_address(text)
    except ValueError:
        return False
    return True


def is_loopback(address: str) -> bool:
    """Whether ``address`` is a loopback IP address (a host name never is)."""
    return _is_ip(address) and ipaddress.ip_address(address).is_loopback


class _Circuit(VirtualCircuit):
    """A circuit that judges clients by :func:`believed_host`, and tells a PV who opens a channel to it."""

    @property
    def client_hostname(self) -> str:
        return believed_host(self._asserted_host, self.circuit.address[0], self.circuit.our_address[0])

    @client_hostname.setter
    def client_hostname(self, asserted: str | None) -> None:
        self._asserted_host = asserted  # None until the client's HostNameRequest

    async def _process_command(self, command: ca.Message) -> object:
        if isinstance(command, ca.CreateChanRequest):
            try:
                entry = self.context[command.name]  # also "PV$", "PV.{...}": names with modifiers
            except KeyError:
                entry = None
            opened = getattr(entry, "channel_opened", None)
            if opened is not None:
                opened(self.client_hostname, self.client_username)
        return await super()._process_command(command)

    async def send(self, *commands: ca.Message) -> object:
        # caproto answers a put with callback that raised (refused, a value it cannot take) with an
        # ErrorResponse alone, not with the put's own reply, which is what a client waiting on the put
        # looks for. Reply to the put itself, with the failure status, as EPICS base does.
        return await super().send(*map(_as_put_reply, commands))


def _as_put_reply(command: ca.Message) -> ca.Message:
    if isinstance(command, ca.ErrorResponse):
        request = command.original_request
        if request.command == ca.WriteNotifyRequest.ID:
            return ca.WriteNotifyResponse(request.data_type, request.data_count, command.status, request.parameter2)
    return command


class NoDelayContext(Context):
    """A caproto Context with Nagle's algorithm off on every client's socket, and :class:`_Circuit` circuits."""

    CircuitClass = _Circuit

    async def tcp_handler(self, client: Any, addr: tuple[str, int]) -> None:
        """Turn Nagle's algorithm off on the client's socket (TCP_NODELAY), then serve it as caproto does."""
        client.writer.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        await super().tcp_handler(client, addr)


def free_port() -> int:
    """A loopback port free for both TCP and UDP, since a CA server binds both."""
    while True:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as tcp:
            tcp.bind(("127.0.0.1", 0))
            port = tcp.getsockname()[1]
        try:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
                udp.bind(("127.0.0.1", port))
            return port
        except OSError:
            continue


def loopback_env(ports: Sequence[int]) -> dict[str, str]:
    """The Channel Access environment of servers and clients on this host alone: clients search the given
    server ports on 127.0.0.1 only, servers listen on loopback and beacon to 127.255.255.255."""
    return {
        "EPICS_CA_ADDR_LIST": " ".join(f"127.0.0.1:{p}" for p in ports),
        "EPICS_CA_AUTO_ADDR_LIST": "NO",
        "EPICS_CAS_INTF_ADDR_LIST": "127.0.0.1",
        "EPICS_CAS_BEACON_ADDR_LIST": "127.255.255.255",
        "EPICS_CAS_AUTO_BEACON_ADDR_LIST": "NO",
    }


def loopback_pva_env(search_port: int) -> dict[str, str]:
    """PV Access likewise: clients search 127.0.0.1 only, on `search_port` (UDP), where servers listening on
    loopback answer; each server's TCP port is its own (EPICS_PVAS_SERVER_PORT)."""
    return {
        "EPICS_PVA_ADDR_LIST": "127.0.0.1",
        "EPICS_PVA_AUTO_ADDR_LIST": "NO",
        "EPICS_PVA_BROADCAST_PORT": str(search_port),
        "EPICS_PVAS_BROADCAST_PORT": str(search_port),
        "EPICS_PVAS_INTF_ADDR_LIST": "127.0.0.1",
    }


def serve(pvdb: Mapping, interfaces: Sequence[str] | None = None,
          beside: Callable[[], Awaitable[None]] | None = None) -> None:
    """Serve ``pvdb`` until the loop ends; KeyboardInterrupt reaches the caller. ``beside`` runs in the
    same loop while it serves (service.pva_mirror: the same PVs over PV Access)."""

    async def main() -> None:
        context = NoDelayContext(pvdb, interfaces)  # the Context must be made inside the running loop
        if beside is None:
            await context.run()
        else:
            await asyncio.gather(context.run(), beside())

    asyncio.run(main())
