"""A caproto server's PVs over PV Access as well (the `pva` extra): a p4p server beside it serves the same
names, mirrored from the caproto PVs.

Each PV becomes an NTScalar (NTScalarArray for a waveform, NTEnum for an enum) with its value, alarm
severity, timestamp and, for numbers, units, format, description, display and control limits (a
setpoint's DRVL/DRVH are its control limits, which is where Heron's PvaMachine reads them). A PVA put
goes the way a CA put goes: through the PV's own `write_as(host, user, value)` where it has one (the
daemon's command PVs: the access rules, then the handler), else its `write`, which runs the PV's put
handler. PV Access names a client by its address, not its host name.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import structlog
from caproto import ChannelType
from p4p.nt import NTEnum, NTScalar
from p4p.server import Server, ServerOperation
from p4p.server.thread import SharedPV

log = structlog.get_logger(__name__)
PERIOD_S = 0.05  # how often changes are looked for
PUT_TIMEOUT_S = 120.0  # the daemon's START waits for its run's checks
SCALAR_CODES = {ChannelType.DOUBLE: "d", ChannelType.FLOAT: "d", ChannelType.LONG: "i", ChannelType.INT: "i",
                ChannelType.STRING: "s", ChannelType.CHAR: "s"}


class PvaMirror:
    """`pvdb`'s PVs (record fields left out) over PV Access, and the PVs of `extra` as given.
    `loop` is the caproto server's event loop, where puts are handed."""

    def __init__(self, pvdb: Mapping[str, Any], loop: asyncio.AbstractEventLoop, interfaces: Sequence[str],
                 extra: Mapping[str, SharedPV] | None = None):
        self.loop = loop
        self._pvs: dict[str, tuple[Any, SharedPV, Any]] = {}  # name → (caproto data, PVA PV, its NT type)
        self._posted: dict[str, tuple] = {}
        for name, data in pvdb.items():
            if "." in name:  # a record's fields: CA's business (.DESC, .EGU, ...)
                continue
            nt = _nt(data)
            pv = SharedPV(nt=nt, initial=_wrap(nt, data))
            if not data.pvspec.read_only:
                pv.put(self._put_handler(data))
            self._pvs[name] = (data, pv, nt)
        providers = {name: pv for name, (_, pv, _) in self._pvs.items()} | dict(extra or {})
        self.server = Server(providers=[providers], conf={"EPICS_PVAS_INTF_ADDR_LIST": " ".join(interfaces)},
                             useenv=True)
        log.info("serving over PV Access", pvs=len(providers), interfaces=list(interfaces))

    def close(self) -> None:
        """Stop the p4p server."""
        self.server.stop()

    def sync(self) -> None:
        """Post every PV whose value, alarm, timestamp or limits changed since the last sync."""
        for name, (data, pv, nt) in self._pvs.items():
            shown = (_plain(data.value), data.timestamp, data.alarm.severity, *_limits(data))
            if self._posted.get(name) != shown:
                pv.post(_wrap(nt, data))
                self._posted[name] = shown

    def _put_handler(self, data: Any) -> Callable[[SharedPV, ServerOperation], None]:
        def put(pv: SharedPV, op: ServerOperation) -> None:
            given = op.value()
            raw = getattr(given, "raw", given)  # the Value behind p4p's unwrapped view
            new = data.enum_strings[raw["value.index"]] if data.data_type == ChannelType.ENUM else raw["value"]
            write_as = getattr(data, "write_as", None)
            job = write_as(_host(op.peer()), op.account(), new) if write_as else data.write(new)
            try:
                asyncio.run_coroutine_threadsafe(_then_sync(job), self.loop).result(PUT_TIMEOUT_S)
            except TimeoutError:  # the put may still take effect: say so rather than "refused"
                op.done(error=f"{data.pvname}: no answer within {PUT_TIMEOUT_S:.0f} s; read the PV for the outcome")
            except Exception as err:  # noqa: BLE001 - every refusal goes back to the client as its put's error
                op.done(error=str(err) or f"{data.pvname}: {new!r} refused")
            else:
                op.done()

        async def _then_sync(job: Any) -> None:
            await job
            self.sync()  # in the loop, as every sync: a client that waits on its put reads what it did

        return put


async def mirror_forever(make: Callable[[asyncio.AbstractEventLoop], PvaMirror]) -> None:
    """Run beside a caproto server (service.ca_server.serve's `beside`): `make` the mirror in its loop, then
    sync it every PERIOD_S until the server stops."""
    mirror = make(asyncio.get_running_loop())
    try:
        while True:
            try:
                mirror.sync()
            except Exception:  # one bad post must not end the mirror (or, raised here, the CA server)
                log.exception("PV Access mirror failed to post")
            await asyncio.sleep(PERIOD_S)
    finally:
        mirror.close()


def _nt(data: Any) -> Any:
    if data.data_type == ChannelType.ENUM:
        return NTEnum(display=True)
    code = SCALAR_CODES[data.data_type]
    array = data.max_length > 1 and data.data_type != ChannelType.CHAR
    number = code != "s"
    return NTScalar(("a" if array else "") + code, display=number, control=number)


def _limits(data: Any) -> tuple:
    return tuple(getattr(data, k, None) for k in ("lower_disp_limit", "upper_disp_limit", "lower_ctrl_limit",
                                                   "upper_ctrl_limit", "units"))


def _wrap(nt: Any, data: Any) -> Any:
    severity = int(data.alarm.severity)
    if isinstance(nt, NTEnum):
        choices = list(data.enum_strings)
        value = data.value if isinstance(data.value, str) else choices[int(bool(data.value))]
        return nt.wrap({"index": choices.index(value), "choices": choices}, timestamp=data.timestamp,
                       severity=severity)
    v = nt.wrap(_plain(data.value), timestamp=data.timestamp, severity=severity)
    if data.data_type not in (ChannelType.STRING, ChannelType.CHAR):
        low, high, ctrl_low, ctrl_high, units = _limits(data)
        precision = getattr(data, "precision", 0) or 0
        v["display.units"] = units or ""
        v["display.description"] = data.pvspec.doc or ""
        v["display.format"] = f"%.{precision}g" if precision else ""
        v["display.limitLow"], v["display.limitHigh"] = float(low or 0.0), float(high or 0.0)
        v["control.limitLow"], v["control.limitHigh"] = float(ctrl_low or 0.0), float(ctrl_high or 0.0)
    return v


def _plain(value: Any) -> Any:
    """A caproto value as PVA takes it: lists for arrays."""
    if isinstance(value, (list, tuple)):
        return list(value)
    if hasattr(value, "tolist"):
        return value.tolist()
    return value


def _host(peer: str) -> str:
    """`ADDRESS:PORT` (IPv6 in brackets) → the address: PV Access says where a client is, not what it is
    called, so an access rule's HAG must name a PVA client by its address."""
    return peer.rsplit(":", 1)[0].strip("[]")
