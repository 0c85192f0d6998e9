"""The simulated machine, in-process: any MachineModel behind magnets that slew, noisy readbacks,
measured outputs with alarms, drift and faults.

One class serves everyone who needs a machine without hardware: the daemon's ``--machine sim:NAME``,
the benchmarks, the unit tests, and the simulated IOC (``ioc_sim``), which serves its state over
Channel Access. Its channels are named as the IOC names them (``service.naming``): each tunable input's
setpoint, readback and (for magnets) trim status; measured-only inputs under their own name; every
model output.

Units are the model's own (PV units). Time advances with ``step(dt)``, or with ``clock`` on every
read and write when one is given.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from models.base import Channel, MachineModel
from models.mismatch import Mismatch, MismatchedModel
from service.machine.base import Machine, Reading, Severity, Status, WriteRefused
from service.naming import default_readback, trim_status

BEAM_LOSS_RESIDUAL = 0.01  # what is left of an intensity-like output when the beam is lost


class SimSettings(BaseModel):
    """Noise and dynamics of the simulated machine. The defaults are a quiet machine that moves at once."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    output_noise: float = Field(0.0, ge=0.0, le=1.0, description="relative rms noise of each output measurement")
    readback_noise: float = Field(
        0.0, ge=0.0, le=0.1, description="rms readback noise, fraction of the channel's range"
    )
    slew: float | None = Field(
        None, gt=0.0, description="readback slew, fraction of the range per second (None: instant)"
    )
    seed: int = 0


@dataclass(frozen=True)
class InputPVs:
    """The channel names of one model input."""

    channel: Channel
    setpoint: str  # the channel's own name; a read-only monitor when ``readback`` is None
    readback: str | None
    trim: str | None
    writable: bool


def input_pvs(channel: Channel, read_only_inputs: Collection[str] = ()) -> InputPVs:
    """Inputs the machine only measures (and a model's read-only inputs) are one read-only channel; the
    others a setpoint/readback pair (read-only setpoint if the input is fixed, low == high)."""
    if channel.name in read_only_inputs or channel.read_only:
        return InputPVs(channel, channel.name, None, None, writable=False)
    return InputPVs(
        channel, channel.name, default_readback(channel.name), trim_status(channel.name), writable=not channel.fixed
    )


@dataclass
class Faults:
    """Injected faults. Set the flags directly; stick readbacks with :meth:`SimMachine.stick`."""

    invalid: bool = False  # every output is served with INVALID severity (COMM status)
    nan: bool = False  # every output reads NaN, with no alarm: the case only a value check catches
    beam_loss: bool = False  # intensity-like outputs collapse to BEAM_LOSS_RESIDUAL, MAJOR/LOLO
    stuck: dict[str, float] = field(default_factory=dict)  # setpoint name → frozen readback value
    forced: dict[str, Reading] = field(default_factory=dict)  # channel name → what it reads, whatever happens


def _span(c: Channel) -> float:
    """What slew and readback noise are fractions of: the range (0 for a fixed input), or for an unbounded
    input its default's size."""
    span = c.high - c.low
    return span if math.isfinite(span) else max(abs(c.default), 1.0)


class SimMachine(Machine):
    """A MachineModel under `mismatch`, served as the channels of a machine (see the module doc); faults
    are injected through `faults` and `stick`."""

    def __init__(
        self,
        model: MachineModel,
        *,
        mismatch: Mismatch | None = None,
        settings: SimSettings = SimSettings(),
        read_only_inputs: Collection[str] = (),
        beam_loss_outputs: Collection[str] = (),
        clock: Callable[[], float] | None = None,
    ):
        self.mismatch = mismatch or Mismatch()
        self.model = MismatchedModel(model.eval(), self.mismatch)
        unknown = sorted(set(beam_loss_outputs) - set(model.output_names))
        if unknown:
            raise ValueError(f"beam_loss_outputs {unknown} are not outputs of the model ({model.output_names})")
        self.beam_loss_outputs = frozenset(beam_loss_outputs)
        self.inputs: tuple[InputPVs, ...] = tuple(input_pvs(c, read_only_inputs) for c in model.inputs)
        self._index = {p.setpoint: i for i, p in enumerate(self.inputs)}
        self._readback_index = {p.readback: i for i, p in enumerate(self.inputs) if p.readback}
        self._trim_index = {p.trim: i for i, p in enumerate(self.inputs) if p.trim}
        self._span = np.array([_span(c) for c in model.inputs])
        self._writable = np.array([p.writable for p in self.inputs])
        self.configured = settings
        self._clock = clock
        self.writes = 0  # accepted writes, for tests that check nothing reached the machine
        self.reset()

    # --- state ---------------------------------------------------------------------------------

    def reset(self) -> None:
        """Back to the model defaults, configured noise, no faults, no drift, a re-seeded generator."""
        self.settings = self.configured
        self.rng = np.random.default_rng(self.settings.seed)
        self.faults = Faults()
        self.setpoints = self.model.defaults().numpy().copy()
        self.positions = self.setpoints.copy()  # what the magnets really are at
        self.model.reset()
        self._cache: tuple[tuple, np.ndarray] | None = None
        self._last = self._clock() if self._clock else 0.0
        self._draw_readbacks()

    def set_model(self, model: MachineModel) -> None:
        """Serve another model with the same channels (e.g. another ion species); drift continues."""
        if (model.input_names, model.output_names) != (self.model.input_names, self.model.output_names):
            raise ValueError("the new model must have the same inputs and outputs as the one it replaces")
        elapsed = self.model.elapsed
        self.model = MismatchedModel(model.eval(), self.mismatch)
        self.model.elapsed = elapsed
        self._cache = None

    def put(self, name: str, value: float) -> float:
        """Set one setpoint; returns the old value. Refuses (ValueError) read-only inputs and values
        outside the channel's range, as an IOC with DRVL/DRVH does; KeyError for an unknown name."""
        i = self._setpoint_index(name)
        self._check(i, value)
        old = float(self.setpoints[i])
        self.setpoints[i] = value
        if self.settings.slew is None and name not in self.faults.stuck:
            self.positions[i] = value
            self._draw_readbacks()
        return old

    def stick(self, name: str) -> None:
        """Freeze a readback where it is now; its magnet stops following the setpoint (a stuck supply)."""
        i = self._setpoint_index(name)
        self.faults.stuck[name] = float(self.readbacks[i])

    def step(self, dt: float) -> None:
        """Let ``dt`` seconds pass: magnets slew toward their setpoints, the mismatch drifts."""
        if dt < 0 or not math.isfinite(dt):
            raise ValueError(f"dt must be a finite non-negative number of seconds, got {dt}")
        free = self._writable.copy()
        for name in self.faults.stuck:
            free[self._index[name]] = False
        if self.settings.slew is None:
            target = self.setpoints
        else:
            max_move = self.settings.slew * self._span * dt
            target = self.positions + np.clip(self.setpoints - self.positions, -max_move, max_move)
        self.positions = np.where(free, target, self.positions)
        self.model.advance(dt)
        self._draw_readbacks()

    def advance(self) -> None:
        """Step to the clock's present time."""
        if self._clock is not None:
            now = self._clock()
            self.step(max(0.0, now - self._last))
            self._last = now

    # --- what the machine shows ----------------------------------------------------------------

    def moving(self) -> np.ndarray:
        """Per input: is its magnet still trimming toward the setpoint."""
        return self._writable & (self.setpoints != self.positions)

    def outputs(self) -> dict[str, Reading]:
        """One measurement of every output at the magnets' present values."""
        clean = self._evaluate()
        noisy = clean * (1.0 + self.settings.output_noise * self.rng.standard_normal(clean.shape))
        readings = {}
        for channel, value in zip(self.model.outputs, noisy):
            severity, status = Severity.NO_ALARM, Status.NO_ALARM
            if not math.isfinite(value):  # the model itself failed here
                severity, status = Severity.INVALID, Status.CALC
            elif self.faults.beam_loss and channel.name in self.beam_loss_outputs:
                value *= BEAM_LOSS_RESIDUAL
                severity, status = Severity.MAJOR, Status.LOLO
            elif channel.low < channel.high and not channel.low <= value <= channel.high:
                # Outside the range the model was made for: flag, the value may be an extrapolation.
                severity, status = Severity.MINOR, (Status.LOW if value < channel.low else Status.HIGH)
            if self.faults.nan:
                value = math.nan
            if self.faults.invalid:
                severity, status = Severity.INVALID, Status.COMM
            readings[channel.name] = Reading(float(value), severity, status=status)
        return readings

    # --- the Machine interface -----------------------------------------------------------------

    def read(self, names: Sequence[str]) -> dict[str, Reading]:
        """Step to the clock's time (`advance`), then read: `faults.forced`, setpoints, readbacks, trim status
        (1 while moving) or outputs (one measurement per read); an unknown name reads as disconnected."""
        self.advance()
        now = time.time()
        outputs: dict[str, Reading] | None = None
        out: dict[str, Reading] = {}
        for name in names:
            if name in self.faults.forced:
                reading = self.faults.forced[name]
            elif name in self._index:
                reading = Reading(float(self.setpoints[self._index[name]]))
            elif name in self._readback_index:
                reading = Reading(float(self.readbacks[self._readback_index[name]]))
            elif name in self._trim_index:
                reading = Reading(float(self.moving()[self._trim_index[name]]))
            else:
                outputs = self.outputs() if outputs is None else outputs
                reading = outputs.get(name) or Reading(math.nan, Severity.INVALID, connected=False)
            out[name] = dataclasses.replace(reading, timestamp=now)
        return out

    def write(self, setpoints: Mapping[str, float], reason: str) -> None:
        """All or nothing: every value is checked before any is set. A fixed input may be written its own value."""
        self.advance()
        changes = {}
        for name, value in setpoints.items():
            if name not in self._index:
                raise WriteRefused(f"{name}: no such setpoint")
            i = self._index[name]
            if self.inputs[i].writable or value != self.setpoints[i]:
                try:
                    self._check(i, value)
                except ValueError as err:
                    raise WriteRefused(str(err)) from None
                changes[name] = float(value)
        for name, value in changes.items():
            self.put(name, value)
        self.writes += 1

    def write_access(self, names: Sequence[str]) -> dict[str, bool]:
        """True for the setpoints of writable inputs; False for fixed and read-only ones and other names."""
        return {n: n in self._index and self.inputs[self._index[n]].writable for n in names}

    def drive_limits(self, names: Sequence[str]) -> dict[str, tuple[float, float] | None]:
        """A setpoint's channel range (what the IOC serves as DRVL/DRVH); None for other names."""
        out: dict[str, tuple[float, float] | None] = {}
        for name in names:
            i = self._index.get(name)
            out[name] = None if i is None else (self.inputs[i].channel.low, self.inputs[i].channel.high)
        return out

    def _check(self, i: int, value: float) -> None:
        pvs = self.inputs[i]
        c = pvs.channel
        if not pvs.writable:
            raise ValueError(f"{c.name} is read-only")
        if not (math.isfinite(value) and c.low <= value <= c.high):
            raise ValueError(f"{c.name}: {value} is outside [{c.low}, {c.high}] {c.unit}")

    # --- internals -----------------------------------------------------------------------------

    def _evaluate(self) -> np.ndarray:
        key = (self.positions.tobytes(), self.model.elapsed if self.model.drifts else 0.0, id(self.model))
        if self._cache is None or self._cache[0] != key:
            with torch.no_grad():
                y = self.model(torch.from_numpy(self.positions)).numpy()
            self._cache = (key, y)
        return self._cache[1]

    def _draw_readbacks(self) -> None:
        noise = self.settings.readback_noise * self._span * self.rng.standard_normal(self.positions.shape)
        self.readbacks = self.positions + noise
        for name, frozen in self.faults.stuck.items():
            self.readbacks[self._index[name]] = frozen

    def _setpoint_index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"{name!r} is not an input of this machine; inputs: {list(self._index)}") from None
