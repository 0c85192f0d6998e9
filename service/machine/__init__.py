"""Machine interface: read and write named channels, settle, measure. Knows nothing of GPs."""

from service.machine.base import (
    Actuator,
    AlarmFault,
    Cancelled,
    Machine,
    MachineFault,
    Measurement,
    MeasurementFault,
    Reading,
    SettleTimeout,
    Severity,
    WriteRefused,
)
from service.machine.guard import Guard, GuardViolation, Limit, WriteRecord
from service.machine.naming import default_readback
from service.machine.sim import SimMachine

__all__ = [
    "Actuator",
    "AlarmFault",
    "Cancelled",
    "Guard",
    "GuardViolation",
    "Limit",
    "Machine",
    "MachineFault",
    "Measurement",
    "MeasurementFault",
    "Reading",
    "SettleTimeout",
    "Severity",
    "SimMachine",
    "WriteRecord",
    "WriteRefused",
    "default_readback",
]
