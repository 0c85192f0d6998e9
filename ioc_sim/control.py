"""The simulator's controls from Python, over Channel Access (pyepics): faults, noise, reset.

For tests and demos that run the IOC as a separate process::

    sim = SimControl("injector")
    sim.reset()
    sim.fault("invalid")             # every output INVALID
    sim.stick("QUAD:IN20:425:BCTRL")
    sim.hang(2.0)                    # the IOC answers nothing for 2 s
    sim.clamp()                      # puts beyond DRVL/DRVH clamped, as EPICS base does

pyepics reports a refused put as a success, so every put here is confirmed by reading it back
(with ``use_monitor=False``: right after a put, the monitor cache may still hold the old value).
"""

from __future__ import annotations

import time
from typing import Literal

import epics

Fault = Literal["invalid", "nan", "beam_loss"]
_FAULT_PV = {"invalid": "FAULT:INVALID", "nan": "FAULT:NAN", "beam_loss": "FAULT:BEAM_LOSS"}


class SimControl:
    def __init__(self, machine: str, prefix: str = "", timeout: float = 5.0):
        self.base = f"{prefix}SIM:{machine.upper()}:"
        self.timeout = timeout

    def pv(self, suffix: str) -> str:
        return self.base + suffix

    def updates(self) -> int:
        """The IOC's update counter (TICK)."""
        value = epics.caget(self.pv("TICK"), timeout=self.timeout, use_monitor=False)
        if value is None:
            raise TimeoutError(f"{self.pv('TICK')} did not answer within {self.timeout} s")
        return int(value)

    def wait_updates(self, n: int = 2, timeout: float = 5.0) -> None:
        """Wait until the IOC has published ``n`` more updates: values set before now are served."""
        target, deadline = self.updates() + n, time.monotonic() + timeout
        while self.updates() < target:
            if time.monotonic() > deadline:
                raise TimeoutError(f"the IOC published fewer than {n} updates in {timeout} s")
            time.sleep(0.02)

    def reset(self) -> None:
        """Setpoints to defaults, faults cleared, noise and species as configured; waits until served."""
        self._put("RESET", 1, expect=0)
        self.wait_updates()

    def fault(self, fault: Fault, on: bool = True) -> None:
        self._put(_FAULT_PV[fault], int(on))
        self.wait_updates()

    def stick(self, setpoint: str) -> None:
        """Freeze the readback of ``setpoint`` (its magnet stops following). ``""`` frees all."""
        self._put("FAULT:STUCK", setpoint)

    def hang(self, seconds: float) -> None:
        """The IOC stops answering for ``seconds``, starting ~50 ms after this returns."""
        # Not read back: the freeze may already have begun.
        epics.caput(self.pv("FAULT:HANG"), seconds, wait=True, timeout=self.timeout)

    def set_noise(self, output: float | None = None, readback: float | None = None) -> None:
        if output is not None:
            self._put("NOISE:OUTPUT", output)
        if readback is not None:
            self._put("NOISE:READBACK", readback)
        self.wait_updates()

    def clamp(self, on: bool = True) -> None:
        """On: a put beyond a setpoint's DRVL/DRVH is clamped to it and succeeds (EPICS base), not refused."""
        self._put("CLAMP", int(on))

    def set_slew(self, ranges_per_second: float) -> None:
        self._put("SLEW", ranges_per_second)

    def set_species(self, species: str) -> None:
        self._put("SPECIES", species)
        self.wait_updates()

    def _put(self, suffix: str, value, expect=None) -> None:
        name = self.pv(suffix)
        epics.caput(name, value, wait=True, timeout=self.timeout)
        # use_monitor=False: the monitor cache may still hold the value from before the put.
        got = epics.caget(name, timeout=self.timeout, as_string=isinstance(value, str), use_monitor=False)
        want = value if expect is None else expect
        if got != want and not (isinstance(got, float) and abs(got - float(want)) <= 1e-9 * max(1.0, abs(got))):
            raise RuntimeError(f"the IOC refused {name} = {value!r} (it reads {got!r})")
