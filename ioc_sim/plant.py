"""The simulated machine's state, without Channel Access: magnets that slew, noisy readbacks, measured
outputs with alarms, drift and faults. The IOC (``ioc_sim.server``) serves it; tests may drive it
directly.

Units: the model's own (PV units). Time: seconds, advanced explicitly by :meth:`Plant.step`.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from ioc_sim.mismatch import Mismatch, MismatchedModel
from ioc_sim.naming import InputPVs, input_pvs
from models.base import MachineModel

BEAM_LOSS_RESIDUAL = 0.01  # what is left of an intensity-like output when the beam is lost


class Severity(IntEnum):
    """EPICS alarm severities (same numbers as caproto's AlarmSeverity)."""

    NO_ALARM = 0
    MINOR = 1
    MAJOR = 2
    INVALID = 3


class Status(IntEnum):
    """The EPICS alarm statuses this simulator uses (same numbers as caproto's AlarmStatus)."""

    NO_ALARM = 0
    HIGH = 4
    LOLO = 5
    LOW = 6
    COMM = 9
    CALC = 12


@dataclass(frozen=True)
class Reading:
    value: float
    severity: Severity = Severity.NO_ALARM
    status: Status = Status.NO_ALARM


class SimSettings(BaseModel):
    """Noise and dynamics of the simulated machine."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    output_noise: float = Field(0.01, ge=0.0, le=1.0, description="relative rms noise of each output measurement")
    readback_noise: float = Field(1e-4, ge=0.0, le=0.1, description="rms readback noise, fraction of the channel's range")
    slew: float = Field(0.5, gt=0.0, description="readback slew rate, fraction of the channel's range per second")
    seed: int = 0


@dataclass
class Faults:
    """Injected faults. Set the flags directly; stick readbacks with :meth:`Plant.stick`."""

    invalid: bool = False  # every output is served with INVALID severity (COMM status)
    nan: bool = False  # every output reads NaN, with no alarm: the case only a value check catches
    beam_loss: bool = False  # intensity-like outputs collapse to BEAM_LOSS_RESIDUAL, MAJOR/LOLO
    stuck: dict[str, float] = field(default_factory=dict)  # setpoint name → frozen readback value


class Plant:
    """One simulated machine: ``model`` seen through ``mismatch``, with slewing readbacks and faults."""

    def __init__(
        self,
        model: MachineModel,
        *,
        mismatch: Mismatch | None = None,
        settings: SimSettings = SimSettings(),
        read_only_inputs: Collection[str] = (),
        beam_loss_outputs: Collection[str] = (),
    ):
        self.mismatch = mismatch or Mismatch()
        self.model = MismatchedModel(model, self.mismatch)
        unknown = sorted(set(beam_loss_outputs) - set(model.output_names))
        if unknown:
            raise ValueError(f"beam_loss_outputs {unknown} are not outputs of the model ({model.output_names})")
        self.beam_loss_outputs = frozenset(beam_loss_outputs)
        self.inputs: tuple[InputPVs, ...] = tuple(input_pvs(c, read_only_inputs) for c in model.inputs)
        self._index = {p.setpoint: i for i, p in enumerate(self.inputs)}
        self._span = np.array([c.high - c.low for c in model.inputs])
        self._writable = np.array([p.writable for p in self.inputs])
        self.configured = settings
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
        self._draw_readbacks()

    def set_model(self, model: MachineModel) -> None:
        """Serve another model with the same channels (e.g. another ion species); drift continues."""
        if (model.input_names, model.output_names) != (self.model.input_names, self.model.output_names):
            raise ValueError("the new model must have the same inputs and outputs as the one it replaces")
        elapsed = self.model.elapsed
        self.model = MismatchedModel(model, self.mismatch)
        self.model.elapsed = elapsed
        self._cache = None

    def put(self, name: str, value: float) -> float:
        """Set a setpoint. Refuses (ValueError) read-only inputs and values outside the channel's range."""
        i = self._setpoint_index(name)
        pvs = self.inputs[i]
        channel = pvs.channel
        if not pvs.writable:
            raise ValueError(f"{name} is read-only")
        if not (math.isfinite(value) and channel.low <= value <= channel.high):
            raise ValueError(f"{name}: {value} is outside [{channel.low}, {channel.high}] {channel.unit}")
        old = float(self.setpoints[i])
        self.setpoints[i] = value
        return old

    def stick(self, name: str) -> None:
        """Freeze a readback where it is now; its magnet stops following the setpoint (a stuck supply)."""
        i = self._setpoint_index(name)
        self.faults.stuck[name] = float(self.readbacks[i])

    def step(self, dt: float) -> None:
        """Let ``dt`` seconds pass: magnets slew toward their setpoints, the mismatch drifts."""
        if dt < 0 or not math.isfinite(dt):
            raise ValueError(f"dt must be a finite non-negative number of seconds, got {dt}")
        max_move = self.settings.slew * self._span * dt
        free = self._writable.copy()
        for name in self.faults.stuck:
            free[self._index[name]] = False
        move = np.clip(self.setpoints - self.positions, -max_move, max_move)
        self.positions = np.where(free, self.positions + move, self.positions)
        self.model.advance(dt)
        self._draw_readbacks()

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
            readings[channel.name] = Reading(float(value), severity, status)
        return readings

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
