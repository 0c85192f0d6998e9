"""SLAC's PV naming: the readback (and trim status) of a setpoint PV.

- ``…:BCTRL`` (magnet setpoint) → readback ``…:BACT`` and trim status ``…:STATCTRLSUB.T`` (non-zero
  while the magnet trims);
- ``…_PDES`` / ``…_ADES`` (RF phase / amplitude setpoint) → readback ``…_S_PV`` / ``…_S_AV`` (the
  "slow" averages that LCLS tools read);
- any other name → ``<name>_RBV`` (the areaDetector/motor convention).

The run config's default readbacks and the simulated IOC's PV names both follow these rules; a run
config can always name the readback itself. A name may carry its protocol, ``ca://NAME`` (as a bare
name) or ``pva://NAME``; a readback keeps its setpoint's.
"""

from __future__ import annotations

CA, PVA = "ca://", "pva://"


def split_protocol(name: str) -> tuple[str, str]:
    """(protocol, PV) of a PV name; a name without one is CA."""
    for protocol in (PVA, CA):
        if name.startswith(protocol):
            return protocol, name[len(protocol):]
    return CA, name

_READBACK_SUFFIX = {":BCTRL": ":BACT", "_PDES": "_S_PV", "_ADES": "_S_AV"}


def default_readback(setpoint: str) -> str:
    """The readback PV of ``setpoint`` by the rules above."""
    for suffix, readback in _READBACK_SUFFIX.items():
        if setpoint.endswith(suffix):
            return setpoint[: -len(suffix)] + readback
    return setpoint + "_RBV"


def trim_status(setpoint: str) -> str | None:
    """The magnet's trim-status PV, for SLAC magnet setpoints only."""
    return setpoint.removesuffix(":BCTRL") + ":STATCTRLSUB.T" if setpoint.endswith(":BCTRL") else None
