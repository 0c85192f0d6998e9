"""Confirming a write by reading it back: what EPICS servers do with a put that they do not refuse.

An EPICS ao record clamps a put at its drive limits (DRVL/DRVH) silently: the put succeeds, over CA
and over PV Access alike. So every write is read back, and a setpoint that does not hold what was
written is a refused write, told apart from a clamp by the limits read again.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

from service.machine.base import Reading, WriteRefused

Limits = Callable[[Sequence[str]], Mapping[str, tuple[float, float] | None]]


@dataclass(frozen=True)
class WriteCheck:
    """How close a read-back setpoint must be to the value written: within `atol`, or `rtol` of that value."""

    rtol: float = 1e-9
    atol: float = 1e-12

    def same(self, a: float, b: float) -> bool:
        """Whether `a` equals `b` within `atol`, or `rtol` of `b`."""
        return abs(a - b) <= max(self.atol, self.rtol * abs(b))

    def confirm(self, setpoints: Mapping[str, float], back: Mapping[str, Reading], drive_limits: Limits) -> None:
        """Raise WriteRefused naming every setpoint whose read-back value is not what was written."""
        wrong = [n for n, v in setpoints.items() if not (back[n].connected and self.same(back[n].value, v))]
        if wrong:
            limits = drive_limits(wrong)
            raise WriteRefused("; ".join(self._not_taken(n, setpoints[n], back[n].value, limits[n]) for n in wrong))

    def _not_taken(self, name: str, wrote: float, found: float, limits: tuple[float, float] | None) -> str:
        if limits is not None:
            low, high = limits
            for field, limit, beyond in (("DRVH", high, wrote > high), ("DRVL", low, wrote < low)):
                if beyond and self.same(found, limit):
                    return f"{name}: wrote {wrote:.9g}, clamped by the IOC at {field} = {limit:.9g}"
        return f"{name}: wrote {wrote:.9g} but it reads back {found:.9g} (refused by the IOC?)"
