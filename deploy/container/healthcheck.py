"""Container health check: HEARTBEAT must advance within a few seconds.

Exit 0 when it did, 1 when it did not or could not be read. Reads the prefix from HERON_PREFIX.
"""

from __future__ import annotations

import os
import sys
import time


def main() -> int:
    import epics

    pv = os.environ.get("HERON_PREFIX", "HERON:") + "HEARTBEAT"
    first = epics.caget(pv, timeout=2.0, connection_timeout=2.0, use_monitor=False)
    if first is None:
        print(f"{pv}: no answer", file=sys.stderr)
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
