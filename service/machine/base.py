"""What the daemon needs from a machine: read channels, write setpoints, settle, measure.

The generic parts (settling and the objective's alarm policy) are written once here, in terms of
`read`, so EPICS, the in-process simulator and the guard share them. Nothing here knows of GPs.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import IntEnum

from models.errors import HeronError
from service.cancel import Cancelled, wait
from service.expression import Expression
from service.problem import Variable


class Severity(IntEnum):
    """EPICS alarm severities (the same numbers as caproto's AlarmSeverity)."""

    NO_ALARM = 0
    MINOR = 1
    MAJOR = 2
    INVALID = 3


class Status(IntEnum):
    """The EPICS alarm statuses (menuAlarmStat; the same numbers as caproto's AlarmStatus)."""

    NO_ALARM = 0
    READ = 1
    WRITE = 2
    HIHI = 3
    HIGH = 4
    LOLO = 5
    LOW = 6
    STATE = 7
    COS = 8
    COMM = 9
    TIMEOUT = 10
    HWLIMIT = 11
    CALC = 12
    SCAN = 13
    LINK = 14
    SOFT = 15
    BAD_SUB = 16
    UDF = 17
    DISABLE = 18
    SIMM = 19
    READ_ACCESS = 20
    WRITE_ACCESS = 21


@dataclass(frozen=True)
class Reading:
    """One sample of a channel, with its alarm."""

    value: float
    severity: Severity = Severity.NO_ALARM
    timestamp: float = 0.0
    connected: bool = True
    status: int = Status.NO_ALARM  # the EPICS alarm status (a code beyond `Status` is kept as a number)

    @property
    def status_name(self) -> str:
        """The alarm status in words, as an operator screen shows it (e.g. HIHI); a code beyond `Status` as a number."""
        return Status(self.status).name if self.status in Status._value2member_map_ else str(self.status)

    @property
    def usable(self) -> bool:
        """A sample that may be averaged: connected, not INVALID and a finite number."""
        return self.connected and self.severity < Severity.INVALID and math.isfinite(self.value)


class MachineFault(HeronError, RuntimeError):
    """The machine cannot be used safely any more; the run must stop and restore."""


class WriteRefused(MachineFault):
    """A write did not take (refused by the server, or not confirmed by readback)."""


class SettleTimeout(MachineFault):
    """A readback did not reach its setpoint within the settle timeout."""


class MeasurementFault(MachineFault):
    """Too many unusable samples (INVALID, disconnected, NaN) in a row."""


class AlarmFault(MachineFault):
    """A reading at MAJOR severity: the policy is to fault and restore."""


@dataclass
class Measurement:
    """The objective averaged over `shots` usable samples, each channel's mean over them and its worst
    severity (discarded samples included), and what was flagged."""

    objective: float
    values: dict[str, float]  # mean of the usable shots, per channel
    severity: dict[str, int]  # worst severity seen, per channel
    flags: list[str] = field(default_factory=list)
    shots: int = 0
    discarded: int = 0


def _never() -> bool:
    return False


def _evaluate(expression: Expression, values: Mapping[str, float]) -> float:
    """The objective of one sample; NaN where the arithmetic fails (log 0, x/0), so it is discarded."""
    try:
        return float(expression(values))
    except (ArithmeticError, ValueError):
        return math.nan


class Machine(ABC):
    """A machine seen as named scalar channels."""

    @abstractmethod
    def read(self, names: Sequence[str]) -> dict[str, Reading]:
        """One batched read; a channel that cannot be read comes back with connected=False."""

    @abstractmethod
    def write(self, setpoints: Mapping[str, float], reason: str) -> None:
        """Write setpoints (batched) and confirm each was taken; raise WriteRefused if not."""

    def close(self) -> None:  # noqa: B027 - optional: most machines hold nothing to release
        """Release connections."""

    def write_access(self, names: Sequence[str]) -> dict[str, bool]:
        """Whether each channel may be written (as far as the machine says; by default it may)."""
        return dict.fromkeys(names, True)

    def drive_limits(self, names: Sequence[str]) -> dict[str, tuple[float, float] | None]:
        """Per setpoint, the (low, high) a write to it must stay within (an IOC's DRVL/DRVH), None
        where the machine does not say. This base knows of none."""
        return dict.fromkeys(names)

    def settle(
        self,
        variables: Sequence[Variable],
        timeout: float,
        poll: float = 0.02,
        cancelled: Callable[[], bool] = _never,
    ) -> float:
        """Wait until every variable's readback is within its tolerance of the setpoint; return the seconds waited.

        Put completion is not settling: a magnet's readback trails its setpoint while it ramps.
        """
        t0 = time.monotonic()
        names = [n for v in variables for n in (v.setpoint_pv, v.readback_pv)]
        while True:
            r = self.read(names)
            waiting = [
                v.setpoint_pv
                for v in variables
                if not (r[v.setpoint_pv].usable and r[v.readback_pv].usable)
                or not v.settled(r[v.setpoint_pv].value, r[v.readback_pv].value)
            ]
            if not waiting:
                return time.monotonic() - t0
            if cancelled():
                raise Cancelled("interrupted while settling")
            if time.monotonic() - t0 > timeout:
                detail = ", ".join(f"{n} (sp {r[n].value:.6g})" for n in waiting[:4])
                raise SettleTimeout(f"readbacks did not settle within {timeout:g} s: {detail}")
            time.sleep(poll)

    def measure_objective(
        self,
        expression: Expression,
        aliases: Mapping[str, str],
        shots: int = 1,
        watch: Sequence[str] = (),
        max_retries: int = 3,
        shot_interval: float = 0.0,
        retry_interval: float = 0.05,
        cancelled: Callable[[], bool] = _never,
    ) -> Measurement:
        """Average `shots` usable samples of the objective, with the alarm policy.

        `aliases` maps expression names to channels. `watch` adds channels (e.g. readbacks) that are
        recorded and alarm-checked but not part of the objective. Policy: an INVALID, disconnected or
        non-finite sample is discarded and retried, and `max_retries` discards in a row fault; MAJOR on
        any channel faults; MINOR is recorded, flagged, and the sample used.
        """
        names = list(dict.fromkeys([*aliases.values(), *watch]))
        sums = dict.fromkeys(names, 0.0)
        worst = dict.fromkeys(names, 0)
        flags: list[str] = []
        objectives: list[float] = []
        discarded = in_a_row = 0
        while len(objectives) < shots:
            if cancelled():
                raise Cancelled("interrupted while measuring")
            r = self.read(names)
            for n in names:
                worst[n] = max(worst[n], int(r[n].severity) if r[n].connected else int(Severity.INVALID))
            bad = [n for n in names if not r[n].usable]
            major = [n for n in names if r[n].usable and r[n].severity >= Severity.MAJOR]
            if major:
                raise AlarmFault(f"MAJOR alarm on {', '.join(f'{n} ({r[n].status_name})' for n in major)}")
            y = math.nan if bad else _evaluate(expression, {a: r[pv].value for a, pv in aliases.items()})
            if bad or not math.isfinite(y):
                discarded += 1
                in_a_row += 1
                what = ", ".join(bad) if bad else f"objective {y}"
                flags.append(f"discarded sample: {what}")
                if in_a_row > max_retries:
                    raise MeasurementFault(f"{in_a_row} unusable samples in a row ({what})")
                wait(retry_interval, cancelled, "measuring")
                continue
            else:
                in_a_row = 0
                objectives.append(y)
                for n in names:
                    sums[n] += r[n].value
                minor = [n for n in names if r[n].severity == Severity.MINOR]
                if minor:
                    flags.append(f"MINOR alarm on {', '.join(f'{n} ({r[n].status_name})' for n in minor)}")
            if len(objectives) < shots and shot_interval > 0:
                wait(shot_interval, cancelled, "waiting between shots")
        return Measurement(
            objective=sum(objectives) / shots,
            values={n: s / shots for n, s in sums.items()},
            severity=worst,
            flags=flags,
            shots=shots,
            discarded=discarded,
        )
