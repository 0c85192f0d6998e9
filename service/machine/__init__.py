"""Machine interface: read and write named channels, settle, measure. Knows nothing of GPs.

The simulated machine (torch, for its model) is imported on first use: a daemon on a real machine
serves its PVs without torch.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from service.machine.base import (
    AlarmFault,
    Cancelled,
    Machine,
    MachineFault,
    Measurement,
    MeasurementFault,
    Reading,
    SettleTimeout,
    Severity,
    Status,
    WriteRefused,
)
from service.machine.guard import Guard, GuardViolation, SetpointChanged, WriteRecord

if TYPE_CHECKING:
    from service.machine.sim import SimMachine, SimSettings


def __getattr__(name: str) -> Any:
    if name in ("SimMachine", "SimSettings"):
        from service.machine import sim

        return getattr(sim, name)
    raise AttributeError(f"module 'service.machine' has no attribute {name!r}")


__all__ = [
    "AlarmFault",
    "Cancelled",
    "Guard",
    "GuardViolation",
    "Machine",
    "MachineFault",
    "Measurement",
    "MeasurementFault",
    "Reading",
    "SetpointChanged",
    "SettleTimeout",
    "Severity",
    "SimMachine",
    "SimSettings",
    "Status",
    "WriteRecord",
    "WriteRefused",
]
