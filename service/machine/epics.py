"""The machine over Channel Access (pyepics).

Channels are created and connected together. With `batch=True` (the default) every get (or put
with completion) goes out before any reply is awaited; with `batch=False` they go one request at a
time. Batching needs a server that sets TCP_NODELAY, as EPICS' rsrv and the simulated IOC do (16
readbacks: 1.9 ms batched vs 5.5 ms one at a time, median on loopback); against a caproto server
that leaves Nagle on, batched replies stall ~40 ms on the client's delayed ACK, so use `batch=False`.
Every put is confirmed by reading the setpoint back, because pyepics reports a put the server
refused as a success.

pyepics keeps one CA context per process and is not safe to drive from many threads at once: use
one EpicsMachine from one thread (the daemon's run thread).
"""

from __future__ import annotations

import ctypes
import functools
import math
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import structlog
from epics import ca

from service.machine.base import Machine, Reading, Severity, WriteRefused
from service.machine.confirm import WriteCheck

log = structlog.get_logger(__name__)

# What pyepics raises when a channel drops under a get: the read's documented path is a disconnected reading.
_CA_FAILURES = (ca.ChannelAccessException, ca.ChannelAccessGetFailure, ca.CASeverityException)


def start_repeater() -> str:
    """A CA repeater in a thread of this process, unless one already runs on this host; returns its address.

    libca learns that a restarted IOC is back from the IOC's beacons, which reach it through the host's
    repeater; without one (pyepics ships no caRepeater), a channel whose IOC was down for minutes
    reconnected 11 s after the IOC came back instead of 3 s (a 2-minute outage on loopback). It binds to
    loopback when every address the daemon searches is on loopback, else to every interface, as
    EPICS's own caRepeater does.
    """
    import os

    from service.ca_server import is_loopback
    from service.machine import repeater

    hosts = [h.rsplit(":", 1)[0] for h in os.environ.get("EPICS_CA_ADDR_LIST", "").split()]
    host = "127.0.0.1" if hosts and all(is_loopback(h) for h in hosts) else "0.0.0.0"
    sock = repeater.bind(host)
    if sock is None:
        log.info("ca repeater already running", port=repeater.port())
    else:
        threading.Thread(target=repeater.serve, args=(sock,), name="ca-repeater", daemon=True).start()
    return host


@functools.cache
def _route_libca_messages() -> None:
    """libca prints its own messages to stderr: make them log lines.

    Two ways out: the context's printf handler (exceptions, "unable to contact CA repeater"), formatted
    here by the C library's vsnprintf from the format and argument list libca passes, and libCom's
    errlog (a circuit reset, a beacon anomaly), whose console echo is turned off once a listener takes
    its messages.
    """
    ca.libca.ca_replace_printf_handler(_CA_PRINTF)
    libcom = next(Path(ca.find_libca()).parent.glob("libCom*.so*"), None)
    if libcom is None:  # a system libca, linked to a libCom pyepics does not name: its messages stay on stderr
        return
    com = ctypes.CDLL(str(libcom))
    com.errlogAddListener(_ERRLOG_LISTENER, None)
    com.eltc(0)


_LIBC = ctypes.CDLL(None)
_LIBC.vsnprintf.argtypes = (ctypes.c_char_p, ctypes.c_size_t, ctypes.c_char_p, ctypes.c_void_p)


_printed: list[str] = []  # libca prints a message in pieces; a line is logged once it ends


def _ca_printf(format: bytes, arguments: int) -> int:
    """libca's printf handler, `int (*)(const char *format, va_list arguments)`."""
    text = ctypes.create_string_buffer(4096)
    written = _LIBC.vsnprintf(text, len(text), format, arguments)
    *lines, rest = ("".join(_printed) + text.value.decode(errors="replace")).split("\n")
    _printed[:] = [rest]
    for line in lines:
        if line.strip(" ."):  # not the rows of dots around an exception
            log.warning("ca message", message=line.strip())
    return written


_CA_PRINTF = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_char_p, ctypes.c_void_p)(_ca_printf)  # kept: C holds it


def _errlog_message(_private: int | None, message: bytes) -> None:
    log.warning("ca message", message=message.decode(errors="replace").strip())


_ERRLOG_LISTENER = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p)(_errlog_message)  # kept: C holds it


def _scalar(value: object) -> float:
    if isinstance(value, np.ndarray):
        value = value.flat[0] if value.size else math.nan
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


class EpicsMachine(Machine):
    """A Machine over Channel Access, used from the thread that made it; channels are made on first use."""

    def __init__(
        self,
        *,
        connect_timeout: float = 2.0,
        get_timeout: float = 2.0,
        put_timeout: float = 10.0,
        confirm_rtol: float = 1e-9,
        confirm_atol: float = 1e-12,
        batch: bool = True,
    ):
        self.batch = batch
        self.connect_timeout = connect_timeout
        self.get_timeout = get_timeout
        self.put_timeout = put_timeout
        self.check = WriteCheck(confirm_rtol, confirm_atol)
        self._chids: dict[str, object] = {}
        self._seen: set[str] = set()  # channels that connected at least once
        self._thread = threading.get_ident()
        # Join the process's one CA context (created here if this is the first CA use), so that a
        # machine made in a worker thread does not get a context of its own.
        ca.use_initial_context()
        _route_libca_messages()

    def _check_thread(self) -> None:
        if threading.get_ident() != self._thread:
            raise RuntimeError("EpicsMachine used from a thread other than the one that created it")

    def _connected(self, names: Sequence[str]) -> dict[str, object]:
        """Channels of `names` that are connected now. New ones get one connect wait, together."""
        fresh = [n for n in names if n not in self._chids]
        for n in fresh:
            self._chids[n] = ca.create_channel(n, connect=False, auto_cb=False)
        deadline = time.monotonic() + self.connect_timeout
        for n in names:
            chid = self._chids[n]
            if n not in self._seen:
                # never connected: wait (the searches for all fresh channels are already out)
                ca.connect_channel(chid, timeout=max(0.01, deadline - time.monotonic()))
            if ca.isConnected(chid):
                self._seen.add(n)
        return {n: self._chids[n] for n in names if ca.isConnected(self._chids[n])}

    def read(self, names: Sequence[str]) -> dict[str, Reading]:
        """One get per channel (batched unless `batch=False`) with its alarm and timestamp; a channel that
        does not connect or fails under the get reads as disconnected."""
        self._check_thread()
        chids = self._connected(names)
        types = {n: ca.promote_type(c, use_time=True) for n, c in chids.items()}
        if self.batch:
            for n, c in list(chids.items()):
                try:
                    ca.get_with_metadata(c, ftype=types[n], wait=False)
                except _CA_FAILURES as err:
                    log.warning("ca read failed", pv=n, error=str(err))
                    del chids[n]
        out: dict[str, Reading] = {}
        for n in names:
            data = None
            if n in chids:
                complete = ca.get_complete_with_metadata if self.batch else ca.get_with_metadata
                try:
                    data = complete(chids[n], ftype=types[n], timeout=self.get_timeout)
                except _CA_FAILURES as err:  # a disconnect under the get: a disconnected reading, retried above
                    log.warning("ca read failed", pv=n, error=str(err))
            if data is None:
                out[n] = Reading(math.nan, Severity.INVALID, time.time(), connected=False)
            else:
                sev = int(data.get("severity", 0) or 0)
                out[n] = Reading(_scalar(data["value"]), Severity(min(max(sev, 0), 3)),
                                 float(data.get("timestamp", 0.0) or 0.0), status=int(data.get("status", 0) or 0))
        return out

    def write(self, setpoints: Mapping[str, float], reason: str) -> None:
        """Puts with completion (batched unless `batch=False`), each confirmed by reading it back."""
        self._check_thread()
        chids = self._connected(list(setpoints))
        missing = [n for n in setpoints if n not in chids]
        if missing:
            raise WriteRefused(f"cannot write {', '.join(missing)}: not connected")
        try:
            if self.batch:
                self._put_batched(chids, setpoints)
            else:
                for n, v in setpoints.items():
                    if ca.put(chids[n], float(v), wait=True, timeout=self.put_timeout) < 0:
                        raise WriteRefused(f"put to {n} did not complete within {self.put_timeout:g} s")
        except ca.ChannelAccessException as err:  # e.g. no write access: a refused write like any other
            raise WriteRefused(f"put refused: {err}") from err
        self.check.confirm(setpoints, self.read(list(setpoints)), self.drive_limits)

    def drive_limits(self, names: Sequence[str]) -> dict[str, tuple[float, float] | None]:
        """Each channel's control limits: what the server checks a put against (an ao record's DRVL/DRVH,
        a caproto PV's control limits). None where the channel does not connect or sets none (both 0)."""
        self._check_thread()
        chids = self._connected(names)
        out: dict[str, tuple[float, float] | None] = {}
        for n in names:
            ctrl = ca.get_ctrlvars(chids[n], timeout=self.get_timeout) if n in chids else None
            low, high = (ctrl or {}).get("lower_ctrl_limit"), (ctrl or {}).get("upper_ctrl_limit")
            if low is None or high is None or (low, high) == (0, 0) or low > high:
                out[n] = None
            else:
                out[n] = (float(low), float(high))
        return out

    def _put_batched(self, chids: Mapping[str, object], setpoints: Mapping[str, float]) -> None:
        done = dict.fromkeys(setpoints, False)

        def completed(pvname: str, data: str) -> None:
            done[data] = True

        for n, v in setpoints.items():
            ca.put(chids[n], float(v), wait=False, callback=completed, callback_data=n)
        deadline = time.monotonic() + self.put_timeout
        while not all(done.values()):
            if time.monotonic() > deadline:
                late = [n for n, ok in done.items() if not ok]
                raise WriteRefused(f"put to {', '.join(late)} did not complete within {self.put_timeout:g} s")
            ca.poll(evt=1e-4, iot=0.01)

    def write_access(self, names: Sequence[str]) -> dict[str, bool]:
        """CA's write access of each channel; False where it does not connect."""
        self._check_thread()
        chids = self._connected(names)
        return {n: n in chids and bool(ca.write_access(chids[n])) for n in names}

    def close(self) -> None:
        """Forget the channels, not clearing them: pyepics caches them by name, and a cleared one never reconnects."""
        # Channels are not cleared: pyepics caches them per name and hands a cleared one back to
        # the next create_channel, which then never connects. Keeping them is cheap and reconnects.
        self._chids.clear()
        self._seen.clear()
