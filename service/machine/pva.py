"""The machine over PV Access (p4p), for PVs a run config names `pva://NAME`.

Does what EpicsMachine does over Channel Access: one batched get with each value's alarm severity and
timestamp (a PV that does not answer in time is a disconnected reading, discarded and retried like
any other), puts with completion, every write confirmed by reading it back, and the drive limits
from an NTScalar's control limits (an ao record's DRVL/DRVH, as qsrv serves them).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import structlog

from service.machine import image
from service.machine.base import Machine, MachineFault, Reading, Severity, Status, WriteRefused
from service.machine.confirm import WriteCheck

log = structlog.get_logger(__name__)


class PvaMachine(Machine):
    """A Machine over PV Access (p4p); making one raises MachineFault where p4p is not installed."""

    def __init__(self, *, get_timeout: float = 2.0, put_timeout: float = 10.0, check: WriteCheck = WriteCheck()):
        try:
            from p4p.client.thread import Context
        except ModuleNotFoundError:
            raise MachineFault("pva:// PVs need p4p, Heron's 'pva' extra: pip install 'p4p>=4.3'") from None
        self.get_timeout, self.put_timeout, self.check = get_timeout, put_timeout, check
        self._context = Context("pva", nt=False)  # plain Values: the alarm and timeStamp fields as served

    def _get(self, names: Sequence[str]) -> list[Any]:
        return self._context.get(list(names), throw=False, timeout=self.get_timeout) if names else []

    def read(self, names: Sequence[str]) -> dict[str, Reading]:
        """One batched get with alarm severity, status and timestamp; a PV that fails or does not answer in
        time reads as disconnected. An image moment (service.machine.image) is reduced from its image's get,
        one get per image however many of its moments are read."""
        images = {n: image.parse(n) for n in names if image.is_image(n)}
        pvs = list(dict.fromkeys(images[n].pv if n in images else n for n in names))
        got = dict(zip(pvs, self._get(pvs)))
        reduced = {m.reduction: _moments(got[m.pv], m) for m in images.values()}
        out: dict[str, Reading] = {}
        for name in names:
            m = images.get(name)
            value = got[name if m is None else m.pv]
            if isinstance(value, Exception):
                log.warning("pva read failed", pv=name, error=f"{type(value).__name__}: {value}")
                out[name] = Reading(math.nan, Severity.INVALID, time.time(), connected=False)
            elif m is None:
                out[name] = _reading(value, _scalar(value["value"]))
            else:
                reading = _reading(value, reduced[m.reduction][m.moment])
                if not math.isfinite(reading.value):  # nothing on the screen: no beam to measure
                    reading = replace(reading, severity=Severity.INVALID)
                out[name] = reading
        return out

    def write(self, setpoints: Mapping[str, float], reason: str) -> None:
        """Puts with completion, each confirmed by reading it back; WriteRefused names every put that failed."""
        names = list(setpoints)
        done = self._context.put(names, [float(v) for v in setpoints.values()], wait=True, throw=False,
                                 timeout=self.put_timeout)
        failed = {n: r for n, r in zip(names, done) if isinstance(r, Exception)}
        if failed:
            raise WriteRefused("; ".join(f"put to {n} failed: {type(e).__name__}: {e}" for n, e in failed.items()))
        self.check.confirm(setpoints, self.read(names), self.drive_limits)

    def drive_limits(self, names: Sequence[str]) -> dict[str, tuple[float, float] | None]:
        """Each PV's control limits; None where it does not answer or sets none (both 0)."""
        out: dict[str, tuple[float, float] | None] = {}
        for name, value in zip(names, self._get(names)):
            answered = not isinstance(value, Exception)
            low, high = (_field(value, f"control.{f}", None) if answered else None for f in ("limitLow", "limitHigh"))
            if low is None or high is None or (low, high) == (0, 0) or low > high:
                out[name] = None
            else:
                out[name] = (float(low), float(high))
        return out

    def close(self) -> None:
        """Close the p4p context."""
        self._context.close()


def _reading(value: Any, number: float) -> Reading:
    """`number` with the alarm and timestamp of the Value it came from."""
    severity = int(_field(value, "alarm.severity", 0))
    stamp = _field(value, "timeStamp.secondsPastEpoch", 0) + 1e-9 * _field(value, "timeStamp.nanoseconds", 0)
    return Reading(number, Severity(min(max(severity, 0), 3)), float(stamp),
                   status=_status(str(_field(value, "alarm.message", ""))))


def _moments(value: Any, m: image.ImageMoment) -> dict[str, float]:
    """The moments of an NTNDArray as got (its `dimension` sizes: x first); NaN for a failed get or a
    value that is no image."""
    try:
        sizes = [int(d["size"]) for d in value["dimension"]]
        pixels = np.asarray(value["value"], dtype=np.float64).reshape(sizes[1], sizes[0])
    except (TypeError, KeyError, ValueError, IndexError):
        return dict.fromkeys(image.MOMENTS, math.nan)
    return image.moments(pixels, m.background, m.threshold, m.pixel_size)


def _status(message: str) -> int:
    """The EPICS alarm status a PVA alarm names: qsrv serves a record's (HIHI, LOLO, ...) as the alarm's
    message, its `status` being PV Access's coarser source (DEVICE, RECORD, ...); other text reads as none."""
    return Status[message] if message in Status.__members__ else Status.NO_ALARM


def _field(value: Any, path: str, default: Any) -> Any:
    try:
        return value[path]
    except (KeyError, AttributeError):
        return default


def _scalar(value: Any) -> float:
    try:
        return float(value[0] if hasattr(value, "__len__") and not isinstance(value, str) else value)
    except (TypeError, ValueError, IndexError):
        return math.nan
