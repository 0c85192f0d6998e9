"""The guard: the only way the daemon writes to a machine.

It sits below the optimizer and checks every write against the run's variables (hard bounds, the
maximum travel per write, and the variables' setpoints as the allowlist), honours dry run, and
journals and logs each write (old value, new value, reason) before it reaches the machine. The
wrapped machine is held privately and never handed out, so code above the guard has no object
through which to write around it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType

import structlog

from service.machine.base import Cancelled, Machine, MachineFault, Reading
from service.problem import Variable
from service.text import listed

log = structlog.get_logger(__name__)


@dataclass(frozen=True)
class WriteRecord:
    """One setpoint write as journalled: the value before, the value written, why, whether in dry run,
    and when (time.time())."""

    pv: str
    old: float
    new: float
    reason: str
    dry_run: bool
    timestamp: float


class GuardViolation(MachineFault):
    """A write the guard refused; nothing was written."""


class SetpointChanged(MachineFault):
    """A setpoint no longer holds what the guard wrote to it (an IOC clamped it to a lowered DRVH,
    someone else wrote it), or its readback disagrees: the machine is not where the run thinks."""


# journal(records, wait): store the records; with wait, only return once they are committed (raise if
# they cannot be), without wait (a restore) never block and never raise
Journal = Callable[[Sequence[WriteRecord], bool], None]


def _never() -> bool:
    return False


class Guard(Machine):
    """A Machine that wraps another and lets through only writes the run's variables allow.

    `variables` are the run's (their setpoint PVs are the allowlist, their bounds and max_travel the
    limits). `write` checks and writes one point; `move` ramps to a target in as many writes as
    max_travel needs, calling `between` (settle) after each. A refused write raises GuardViolation and
    touches nothing. With `dry_run` nothing reaches the machine; `journal` receives every write
    (WriteRecord: pv, old, new, reason) before the machine does. Once `cancelled()` is true (ABORT),
    every write but a `restore` raises Cancelled before it reaches the machine.
    """

    def __init__(
        self,
        machine: Machine,
        variables: Sequence[Variable],
        *,
        dry_run: bool = False,
        journal: Journal | None = None,
        cancelled: Callable[[], bool] = _never,
        max_ramp: int = 200,
    ):
        self.__machine = machine
        self.max_ramp = max_ramp
        self._limits = {v.setpoint_pv: v for v in variables}
        self.dry_run = dry_run
        self._journal = journal
        self._cancelled = cancelled
        self._dry_setpoints: dict[str, float] = {}  # what dry run "wrote", so ramps check travel from there
        self._written: dict[str, float] = {}  # the value last written to each setpoint, which it must hold

    @property
    def limits(self) -> Mapping[str, Variable]:
        """The variables by setpoint PV, read-only: only `allow` widens their bounds."""
        return MappingProxyType(self._limits)

    def read(self, names: Sequence[str]) -> dict[str, Reading]:
        """The wrapped machine's reading, unchanged: dry-run values do not show here (see `current`)."""
        return self.__machine.read(names)

    def write_access(self, names: Sequence[str]) -> dict[str, bool]:
        """The wrapped machine's write access."""
        return self.__machine.write_access(names)

    def close(self) -> None:
        """Close the wrapped machine."""
        self.__machine.close()

    def drive_limits(self, names: Sequence[str]) -> dict[str, tuple[float, float] | None]:
        """The wrapped machine's drive limits."""
        return self.__machine.drive_limits(names)

    def narrow(self, variables: Sequence[Variable]) -> None:
        """Take the bounds of `variables` where they are narrower (a box clipped to the drive limits at
        START); never widens (only `allow` does)."""
        for v in variables:
            lim = self._limits.get(v.setpoint_pv)
            if lim is None:
                raise GuardViolation(f"{v.setpoint_pv} is not a setpoint of this run")
            low, high = max(lim.low, v.low), min(lim.high, v.high)
            if low > high:
                raise GuardViolation(f"{v.setpoint_pv}: [{v.low}, {v.high}] does not overlap [{lim.low}, {lim.high}]")
            self._limits[v.setpoint_pv] = lim.model_copy(update={"low": low, "high": high})

    def current(self, names: Sequence[str]) -> dict[str, float]:
        """Present setpoints (dry-run values where dry run moved them); fault if one is unreadable."""
        r = self.__machine.read(names)
        bad = [n for n in names if not r[n].usable]
        if bad:
            raise MachineFault(f"cannot read current setpoint of {', '.join(bad)}")
        return {n: self._dry_setpoints.get(n, r[n].value) if self.dry_run else r[n].value for n in names}

    def snapshot(self, names: Sequence[str]) -> dict[str, float]:
        """Read the present setpoints and allow writes back to them (see `allow`)."""
        values = self.current(names)
        self.allow(values)
        return values

    def allow(self, values: Mapping[str, float]) -> None:
        """Widen each setpoint's bounds just enough to include `values`, so a restore can return there.

        A machine may start a run outside the optimization box; the place it was is known to be safe.
        """
        for pv, v in values.items():
            lim = self._limit(pv, v, "allow")
            if not lim.low <= v <= lim.high:
                log.info("bounds widened to the snapshot", pv=pv, value=v, low=lim.low, high=lim.high)
                self._limits[pv] = lim.model_copy(update={"low": min(lim.low, v), "high": max(lim.high, v)})

    def check(self, setpoints: Mapping[str, float], old: Mapping[str, float] | None) -> None:
        """Raise GuardViolation unless every write is allowed, finite, in bounds and within travel.

        With `old` None only the targets are checked, not the travel to them.
        """
        for pv, new in setpoints.items():
            limit = self._limit(pv, new, "write")
            if not limit.low <= new <= limit.high:
                raise GuardViolation(f"{pv}: {new:.9g} is outside its bounds [{limit.low:.9g}, {limit.high:.9g}]")
            if old is not None and not limit.within_travel(old[pv], new):
                raise GuardViolation(
                    f"{pv}: move {old[pv]:.9g} → {new:.9g} exceeds max travel {limit.max_travel:.9g} per write"
                )

    def _limit(self, pv: str, value: float, action: str) -> Variable:
        """`pv`'s limits, once `value` is known finite and `pv` a setpoint of this run (`action`: what was asked)."""
        limit = self._limits.get(pv)
        if limit is None:
            raise GuardViolation(f"{pv} is not a setpoint of this run; refusing to {action} it")
        if not math.isfinite(value):
            raise GuardViolation(f"{pv}: refusing to {action} non-finite value {value}")
        return limit

    def write(self, setpoints: Mapping[str, float], reason: str) -> None:
        """One write, checked (travel from the present setpoints) and journalled before it reaches the machine
        (which in dry run it does not); raises Cancelled once aborted."""
        self._write(setpoints, reason, None)

    def _write(
        self, setpoints: Mapping[str, float], reason: str, old: Mapping[str, float] | None, restoring: bool = False
    ) -> None:
        """`old`: the present setpoints if just read (by `move`), else they are read here."""
        if not restoring and self._cancelled():
            raise Cancelled(f"aborted before writing ({reason})")
        setpoints = {pv: float(v) for pv, v in setpoints.items()}
        unknown = [pv for pv in setpoints if pv not in self._limits]
        if unknown:
            raise GuardViolation(f"{', '.join(unknown)} not a setpoint of this run; refusing to write")
        if old is None:
            old = self.current(list(setpoints))
        self.check(setpoints, old)
        now = time.time()
        records = [WriteRecord(pv, old[pv], new, reason, self.dry_run, now) for pv, new in setpoints.items()]
        if self._journal is not None:
            self._journal(records, not restoring)  # committed before the machine is touched (but a restore)
        for rec in records:
            log.info("write", pv=rec.pv, old=rec.old, new=rec.new, reason=reason, dry_run=self.dry_run)
        if self.dry_run:
            self._dry_setpoints.update(setpoints)
        else:
            self._written.update(setpoints)  # before the write: a write that half took is checked too
            self.__machine.write(setpoints, reason)

    def check_held(self, variables: Sequence[Variable], readbacks: bool = True) -> None:
        """Raise SetpointChanged unless each variable's setpoint still holds the value last written to it
        and (with `readbacks`) its readback agrees, both within the variable's tolerance; one batched
        read. Variables not written by this guard pass, and so does everything in dry run."""
        written = [v for v in variables if v.setpoint_pv in self._written]
        if self.dry_run or not written:
            return
        r = self.__machine.read([n for v in written for n in (v.setpoint_pv, v.readback_pv)])
        wrong = []
        for v in written:
            value, sp, rb = self._written[v.setpoint_pv], r[v.setpoint_pv], r[v.readback_pv]
            if not (sp.usable and v.settled(value, sp.value)):
                wrong.append(f"{v.setpoint_pv} holds {sp.value:.9g}, not the {value:.9g} written")
            elif readbacks and not (rb.usable and v.settled(value, rb.value)):
                wrong.append(f"{v.readback_pv} reads {rb.value:.9g}, not the {value:.9g} written to {v.setpoint_pv}")
        if wrong:
            raise SetpointChanged(f"setpoint changed under the run: {listed(wrong, 2, '; ')}")

    def restore(self, snapshot: Mapping[str, float], reason: str, between: Callable[[], object] | None = None) -> int:
        """Go back to `snapshot` (values known to be safe) from wherever the machine is, even outside the
        bounds (an IOC that restarted at its defaults): the bounds are widened to hold both ends, max travel
        still holds, ABORT does not stop it, and it never waits for the journal. The one restore path, for
        end actions, aborts, faults and the operator's RESTORE."""
        self.allow(self.current(list(snapshot)))
        self.allow(snapshot)
        return self.move(snapshot, reason, between, restoring=True)

    def move(
        self,
        targets: Mapping[str, float],
        reason: str,
        between: Callable[[], object] | None = None,
        restoring: bool = False,
    ) -> int:
        """Go to `targets` in as few writes as max travel allows; `between` runs after each (settle).

        Returns the number of writes. Every intermediate point lies on the straight line from the
        present setpoints, so it stays inside any box that holds both ends.
        """
        targets = {pv: float(v) for pv, v in targets.items()}
        self.check(targets, None)
        old = self.current(list(targets))
        if not restoring and not self.dry_run:
            self._check_unchanged(old)
        n = self.ramp_length(old, targets)
        while n <= self.max_ramp and not self._within_travel(old, path := self._ramp(old, targets, n)):
            n += 1  # rounding put one step a hair over the limit
        if n > self.max_ramp:
            raise GuardViolation(
                f"move needs {n} writes at the allowed max travel (more than {self.max_ramp}); refusing"
            )
        for k, point in enumerate(path, start=1):
            # the first step's travel is checked against the values read just above; later steps
            # (after `between`, which may take seconds) read the machine again
            self._write(point, reason if n == 1 else f"{reason} (ramp {k}/{n})", old if k == 1 else None, restoring)
            if between is not None:
                between()
        self.check_held([self._limits[pv] for pv in targets], readbacks=between is not None)  # settled: readbacks too
        return n

    def _check_unchanged(self, current: Mapping[str, float]) -> None:
        """Between writes, a setpoint must still hold what was last written to it."""
        changed = [f"{pv} holds {value:.9g}, not the {self._written[pv]:.9g} written"
                   for pv, value in current.items()
                   if pv in self._written and not self._limits[pv].settled(self._written[pv], value)]
        if changed:
            raise SetpointChanged(f"setpoint changed under the run: {listed(changed, 2, '; ')}")

    def ramp_length(self, old: Mapping[str, float], targets: Mapping[str, float]) -> int:
        """How many writes a move from `old` to `targets` takes at the allowed max travel."""
        travels = {pv: self._limits[pv].max_travel for pv in targets}
        return max([1] + [math.ceil(abs(t - old[pv]) / d) for pv, t in targets.items() if (d := travels[pv])])

    @staticmethod
    def _ramp(old: Mapping[str, float], targets: Mapping[str, float], n: int) -> list[dict[str, float]]:
        return [{pv: old[pv] + (t - old[pv]) * k / n for pv, t in targets.items()} for k in range(1, n)] + [
            dict(targets)
        ]

    def _within_travel(self, old: Mapping[str, float], path: list[dict[str, float]]) -> bool:
        return all(self._limits[pv].within_travel(a[pv], v) for a, b in zip([old, *path], path) for pv, v in b.items())
