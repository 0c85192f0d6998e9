"""An in-process machine over a MachineModel: the fast stand-in for benchmarks and unit tests.

Setpoints are the model's inputs, outputs are computed at the readbacks, so a slewing magnet is seen
half-way. Writes outside a channel's range are refused, as an IOC with DRVL/DRVH would.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence

import torch

from models.base import MachineModel
from service.machine.base import Machine, Reading, Severity, WriteRefused
from service.machine.naming import default_readback


class SimMachine(Machine):
    def __init__(
        self,
        model: MachineModel,
        *,
        noise: float = 0.0,
        slew: float | None = None,
        readback_of: Callable[[str], str] = default_readback,
        seed: int = 0,
        clock: Callable[[], float] = time.monotonic,
    ):
        """`noise`: relative Gaussian noise on outputs; `slew`: readback speed in units/s (None: instant)."""
        self.model = model.eval()
        self.noise = noise
        self.slew = slew
        self._clock = clock
        self._rng = torch.Generator().manual_seed(seed)
        self._channels = {c.name: c for c in model.inputs}
        self._setpoint = {c.name: float(c.default) for c in model.inputs}
        self._readback = dict(self._setpoint)
        self._rb_name = {readback_of(n): n for n in self._setpoint}
        self._last = clock()
        self._faults: dict[str, Reading] = {}
        self.writes = 0

    def inject(self, name: str, reading: Reading | None) -> None:
        """Force what a channel reads (a fault), or clear it with None."""
        if reading is None:
            self._faults.pop(name, None)
        else:
            self._faults[name] = reading

    def _advance(self) -> None:
        now = self._clock()
        dt, self._last = now - self._last, now
        for n, sp in self._setpoint.items():
            if self.slew is None:
                self._readback[n] = sp
            else:
                rb = self._readback[n]
                self._readback[n] = rb + max(-self.slew * dt, min(self.slew * dt, sp - rb))

    def read(self, names: Sequence[str]) -> dict[str, Reading]:
        self._advance()
        now = time.time()
        out: dict[str, Reading] = {}
        outputs: dict[str, float] | None = None
        for name in names:
            if name in self._faults:
                out[name] = self._faults[name]
            elif name in self._setpoint:
                out[name] = Reading(self._setpoint[name], timestamp=now)
            elif name in self._rb_name:
                out[name] = Reading(self._readback[self._rb_name[name]], timestamp=now)
            else:
                if outputs is None:
                    outputs = self._outputs()
                value = outputs.get(name)
                out[name] = Reading(math.nan, Severity.INVALID, now, connected=False) if value is None else Reading(value, timestamp=now)
        return out

    def _outputs(self) -> dict[str, float]:
        y = self.model.evaluate(self._readback)
        values = {}
        for name, v in y.items():
            v = float(v)
            if self.noise:
                v *= 1.0 + self.noise * float(torch.randn((), generator=self._rng, dtype=torch.float64))
            values[name] = v
        return values

    def write(self, setpoints: Mapping[str, float], reason: str) -> None:
        for name, value in setpoints.items():
            c = self._channels.get(name)
            if c is None:
                raise WriteRefused(f"{name}: no such setpoint")
            if c.fixed and value != c.default:
                raise WriteRefused(f"{name}: read-only (fixed at {c.default})")
            if not c.low <= value <= c.high:
                raise WriteRefused(f"{name}: {value} outside [{c.low}, {c.high}]")
        self._advance()
        self._setpoint.update({n: float(v) for n, v in setpoints.items()})
        self.writes += 1
