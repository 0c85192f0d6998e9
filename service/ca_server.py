"""caproto's asyncio CA server with Nagle's algorithm off: what every Heron server runs on.

caproto creates its TCP sockets with ``proto=0``, and asyncio sets TCP_NODELAY only on sockets
whose proto is IPPROTO_TCP. With Nagle on, a response written while an earlier one is still
unacknowledged waits for the client's delayed ACK (~40 ms on Linux): a read of 21 PVs in flight at
once took 44 ms instead of 2 ms.
"""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Mapping, Sequence

from caproto.asyncio.server import Context


class NoDelayContext(Context):
    async def tcp_handler(self, client, addr):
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


def serve(pvdb: Mapping, interfaces: Sequence[str] | None = None) -> None:
    """Serve ``pvdb`` until the loop ends; KeyboardInterrupt reaches the caller."""

    async def main() -> None:
        await NoDelayContext(pvdb, interfaces).run()  # the Context must be made inside the running loop

    asyncio.run(main())
