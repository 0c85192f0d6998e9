"""Container health check: the daemon's HEARTBEAT must advance within a few seconds.

Exit 0 when it did, 1 when it did not or could not be read. It asks the daemon itself, not the
machine's gateway that the env file's EPICS_CA_ADDR_LIST names: the first of EPICS_CAS_INTF_ADDR_LIST's
interfaces (127.0.0.1 when unset or 0.0.0.0) at EPICS_CA_SERVER_PORT (5064 when unset). Reads the
prefix from HERON_PREFIX.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Mapping


def daemon_address(environ: Mapping[str, str]) -> str:
    """host:port of the daemon's CA server, from its environment (see the module docstring)."""
    interfaces = environ.get("EPICS_CAS_INTF_ADDR_LIST", "").split()
    host = interfaces[0] if interfaces and interfaces[0] != "0.0.0.0" else "127.0.0.1"
    return f"{host}:{environ.get('EPICS_CA_SERVER_PORT') or 5064}"


def main() -> int:
    """0 if HEARTBEAT advanced within a few seconds, else 1."""
    # libca reads these when pyepics first talks CA: set them before.
    os.environ.update(EPICS_CA_ADDR_LIST=daemon_address(os.environ), EPICS_CA_AUTO_ADDR_LIST="NO")
    os.environ.pop("EPICS_CA_NAME_SERVERS", None)
    import epics

    pv = os.environ.get("HERON_PREFIX", "HERON:") + "HEARTBEAT"
    first = epics.caget(pv, timeout=2.0, connection_timeout=2.0, use_monitor=False)
    if first is None:
        print(f"{pv}: no answer from {os.environ['EPICS_CA_ADDR_LIST']}", file=sys.stderr)
        return 1
    time.sleep(2.5)  # the heartbeat ticks at 1 Hz
    second = epics.caget(pv, timeout=2.0, connection_timeout=2.0, use_monitor=False)
    if second is None:
        print(f"{pv}: no answer the second time", file=sys.stderr)
        return 1
    if second <= first:
        print(f"{pv}: stuck at {second}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
