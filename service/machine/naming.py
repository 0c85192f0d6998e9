"""Readback PV of a setpoint PV, by SLAC's naming (the same rules as the simulated IOC's).

`…:BCTRL` → `…:BACT`; RF `…_PDES`/`…_ADES` → `…_S_PV`/`…_S_AV`; anything else → `…_RBV`.
A run config can always name the readback itself.
"""

from __future__ import annotations

_READBACK_SUFFIX = {":BCTRL": ":BACT", "_PDES": "_S_PV", "_ADES": "_S_AV"}


def default_readback(setpoint: str) -> str:
    for suffix, readback in _READBACK_SUFFIX.items():
        if setpoint.endswith(suffix):
            return setpoint[: -len(suffix)] + readback
    return setpoint + "_RBV"
