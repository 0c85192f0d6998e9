"""Machine interface: read and write named channels, settle, measure. Knows nothing of GPs."""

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
from service.machine.guard import Guard, GuardViolation, WriteRecord
from service.machine.sim import SimMachine, SimSettings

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
    "SettleTimeout",
    "Severity",
    "SimMachine",
    "SimSettings",
    "Status",
    "WriteRecord",
    "WriteRefused",
]
