"""The run-control PVs, served with caproto (the README's table lists them).

Put handlers only ask the Runner (a quick check under a lock); a 10 Hz task copies the Runner's
status into the PVs, and a 1 Hz heartbeat feeds the systemd watchdog and lists the configs. Nothing
here blocks. Each PV is served as a record of the type it mimics (ai, longin, mbbi, lsi, waveform...),
so `.DESC`, `.EGU`, `.SEVR`, `.RTYP` and the other fields answer; every field is read-only. The
per-evaluation PVs (OBJ, OBJ_BEST, PRIOR_*, VAR_VALUES, VAR_BEST, EVAL) get one update per evaluation,
stamped with the evaluation's time.

MSG is a long-string input (lsi): a plain read (DBR_STRING) gets its first 40 characters as text, and
`MSG.VAL$` the whole line as a char array (`caproto-get -S`, pyepics `as_string=True`, Phoebus format
"string"), as for EPICS base's own lsi records.

Who may write a command PV is the group's AccessRules' decision (service.daemon.access), per client
host and user: a refused client sees the PV without write access, and a write it sends anyway fails.
"""

from __future__ import annotations

import asyncio
import contextvars
import functools
import logging
import math
import re
import time
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING, Any, ClassVar

import structlog
from caproto import AccessRights, AlarmSeverity, AlarmStatus, ChannelData, ChannelType, Forbidden
from caproto.server import PVGroup, pvproperty
from caproto.server.server import PVGroupMeta

from models.errors import HeronError
from service.daemon.access import AccessRules, loopback_only
from service.daemon.configs import config_names
from service.daemon.runner import COMMANDS, STATES, Runner
from service.daemon.samples import Sample
from service.daemon.status import PER_EVALUATION, SHOWN, RunStatus
from service.text import MSG_SIZE, clip

log = structlog.get_logger(__name__)

MAX_VARS = 128  # length of the VAR_* waveforms: fel73 tunes 73 quads
MAX_CONFIGS = 256
REFUSAL_SIZE = 4095  # LAST_REFUSAL holds a refusal whole
PUBLISH_PERIOD = 0.1
UNIT_PVS = tuple(name for name, pv in SHOWN.items() if pv.objective_unit)  # in the objective's unit


def _ro_double(name: str, doc: str, **kw: Any) -> pvproperty:
    return pvproperty(name=name, value=math.nan, read_only=True, doc=doc, precision=6, record="ai", **kw)


def _ro_long(name: str, doc: str) -> pvproperty:
    return pvproperty(name=name, value=0, read_only=True, doc=doc, record="longin")


def _ro_wave(name: str, doc: str) -> pvproperty:
    return pvproperty(name=name, value=[], dtype=float, max_length=MAX_VARS, read_only=True, doc=doc,
                      precision=6, record="waveform")


def _ro_strings(name: str, doc: str, max_length: int = MAX_VARS) -> pvproperty:
    return pvproperty(name=name, value=[""], dtype=ChannelType.STRING, max_length=max_length, read_only=True,
                      doc=doc, record="waveform")


def _ro_string(name: str, doc: str) -> pvproperty:
    return pvproperty(name=name, value="", dtype=ChannelType.STRING, read_only=True, record="stringin", doc=doc)


_READ_ONLY = {"double": _ro_double, "long": _ro_long, "doubles": _ro_wave, "strings": _ro_strings,
              "string": _ro_string}


def _served(value: Any, kind: str) -> Any:
    """A status value as its PV takes it: an empty string waveform as one empty string, a string within DBR's 40."""
    if kind == "strings":
        return value or [""]
    return value[:39] if kind == "string" else value


def _string(name: str, doc: str) -> pvproperty:
    return pvproperty(name=name, value="", dtype=ChannelType.STRING, string_encoding="utf-8", doc=doc,
                      record="stringout")


class AccessDenied(HeronError, Forbidden):
    """A write from a client the access rules do not let write this PV."""


class RefusalFilter(logging.Filter):
    """caproto logs a refused write as an error with a traceback; the daemon has logged it once already."""

    def filter(self, record: logging.LogRecord) -> bool:
        """Drop caproto's record of a write refused as AccessDenied; pass every other."""
        return not (record.exc_info and isinstance(record.exc_info[1], AccessDenied))


class _Guarded(ChannelData):
    """Mixin for the writable PV data classes: the group's access rules decide who may write."""

    group: RunControl  # set by caproto's PvpropertyData, with pvname
    pvname: str

    def check_access(self, hostname: str | None, username: str | None) -> AccessRights:
        return self.group.access_rights(self, hostname, username)

    def channel_opened(self, hostname: str | None, username: str | None) -> None:
        """Called by service.ca_server's circuit for each channel a client opens to this PV."""
        if AccessRights.WRITE not in self.check_access(hostname, username):
            log.info("channel without write access", pv=self.pvname, host=hostname, user=username)

    async def auth_write(self, hostname: str, username: str, data: Any, data_type: ChannelType, metadata: Any,
                         **kwargs: Any) -> Any:
        write = super().auth_write
        return await self.write_as(hostname, username, data,
                                   lambda: write(hostname, username, data, data_type, metadata, **kwargs))

    async def write_as(self, hostname: str | None, username: str | None, data: Any,
                       write: Callable[[], Awaitable[Any]] | None = None) -> Any:
        """A client's write, over CA (`auth_write`) or PV Access (service.daemon.pva_server): the access
        rules, then the PV's own write (`write`; default: its value handler with `data`)."""
        if AccessRights.WRITE not in self.check_access(hostname, username):
            log.warning("write refused", pv=self.pvname, host=hostname, user=username)
            raise AccessDenied(f"{self.pvname}: no write access for {username} on {hostname}")
        log.info("pv write", pv=self.pvname, host=hostname, user=username)
        # The put handler runs inside: its log lines (the runner's "command") name the client too.
        with structlog.contextvars.bound_contextvars(host=hostname, user=username):
            try:
                return await (write() if write is not None else self.write(data))
            except Exception as err:  # e.g. a CMD value that is no command: refused by caproto before our putter
                why = str(err) or f"{_plain(data)!r} is not a value it takes"
                if getattr(self, "enum_strings", None):
                    why += f" (one of {', '.join(self.enum_strings)})"
                self.group.runner.refuse(self.pvname.removeprefix(self.group.prefix), why)
                await self.group.publish()  # before the client hears of the refusal and reads LAST_REFUSAL
                raise


# The read-only PVs that show a RunStatus field as it is, made from its declaration (service.daemon.status)
if TYPE_CHECKING:  # to a type checker, a PVGroup (its PVs are reached by name)
    class StatusPVs(PVGroup):
        """The status PVs."""
else:
    StatusPVs = PVGroupMeta("StatusPVs", (PVGroup,), {
        name: _READ_ONLY[pv.kind](pv.name, pv.doc, **({"units": pv.units} if pv.units else {}))
        for name, pv in SHOWN.items()
    })


class RunControl(StatusPVs):
    """The run-control PVs: a put asks the Runner, and `publish` copies the Runner's status into the PVs."""

    # Every writable PV's data class asks access_rights(); read-only ones stay read-only for everyone.
    type_map: ClassVar[dict] = {
        dtype: type(f"Guarded{cls.__name__}", (_Guarded, cls), {}) for dtype, cls in PVGroup.type_map.items()
    }

    # Each doc is the PV's .DESC: at most 40 characters (caproto serves a longer one as empty).
    cmd = pvproperty(name="CMD", value="NONE", enum_strings=COMMANDS, dtype=ChannelType.ENUM, record="mbbo",
                     doc="command; CMD_SEQ +1 when accepted")
    config = _string("CONFIG", "run config to START (one of CONFIGS)")
    target_run = _string("TARGET_RUN", "run for RESUME/RESTORE (empty: latest)")
    seed_run = _string("SEED_RUN", "run whose data seeds START (empty: none)")
    configs = _ro_strings("CONFIGS", "run configs START takes", MAX_CONFIGS)
    state = pvproperty(name="STATE", value="IDLE", enum_strings=STATES, dtype=ChannelType.ENUM, read_only=True,
                       alarm_group="state", record="mbbi", doc="run state (FAULT is a MAJOR alarm)")
    msg = pvproperty(name="MSG", value="", max_length=MSG_SIZE + 1, string_encoding="utf-8", read_only=True,
                     report_as_string=True, alarm_group="msg", record="lsi", doc="status line (all of it: MSG.VAL$)")
    last_refusal = pvproperty(name="LAST_REFUSAL", value="", max_length=REFUSAL_SIZE + 1, string_encoding="utf-8",
                              read_only=True, report_as_string=True, record="lsi",
                              doc="last refusal, until the next command")
    unrestored = pvproperty(name="UNRESTORED", value="", dtype=ChannelType.STRING, read_only=True,
                            alarm_group="unrestored", record="stringin", doc="run maybe off its snapshot (MINOR)")
    heartbeat = _ro_long("HEARTBEAT", "+1 per second")
    dry_run = pvproperty(name="DRY_RUN", value=False, record="bo", doc="On: compute, log, never write")

    def __init__(
        self,
        *args: Any,
        runner: Runner,
        access: AccessRules | None = None,
        on_ready: Callable[[], None] = lambda: None,
        on_beat: Callable[[], None] = lambda: None,
        **kwargs: Any,
    ) -> None:
        super().__init__(*args, **kwargs)
        self.runner = runner
        self.access = access or loopback_only()
        self._on_ready = on_ready
        self._on_beat = on_beat
        self._shown: dict[str, object] = {}
        self._last_sample: Sample | None = None
        for pv in self.pvdb.values():  # a record's fields (.DESC, .EGU, .PROC, ...) are read by anyone, written by none
            for f in getattr(pv, "fields", {}).values():
                setattr(f, "check_access", _read_only)  # noqa: B010 - an instance's own access rule

    @cmd.putter
    async def cmd(self, instance: ChannelData, value: Any) -> Any:
        """Hand the command to the Runner and wait, in a thread, for its decision; CMD then reads NONE again."""
        if value != "NONE":
            # A START waits for its run's checks (the prior loads, the machine answers): in a thread, so
            # that the server goes on answering; the put completes once the command is decided.
            # (in this task's context: the runner's "command" log line names the client)
            command = functools.partial(self.runner.command, value, self.config.value, self.target_run.value,
                                        seed_run=self.seed_run.value)
            await asyncio.get_running_loop().run_in_executor(None, contextvars.copy_context().run, command)
            await self.publish()
        return "NONE"

    @config.putter
    async def config(self, instance: ChannelData, value: Any) -> Any:
        """Take the run config's name, unless a run is active: then the old name stays and MSG says why."""
        if self.runner.may_change("CONFIG"):
            return value
        await self.publish()
        return instance.value

    @dry_run.putter
    async def dry_run(self, instance: ChannelData, value: Any) -> Any:
        """Turn dry run on or off through the Runner; while a run is active the value stays and MSG says why."""
        on = value in (True, 1, "On")
        ok, _ = self.runner.set_dry_run(on)
        await self.publish()
        return on if ok else self.runner.status().dry_run

    @heartbeat.startup
    async def heartbeat(self, instance: ChannelData, async_lib: Any) -> None:
        """At server start: list the configs, call on_ready, then publish every PUBLISH_PERIOD and beat once a second.

        Each beat adds 1 to HEARTBEAT, lists the configs again and calls on_beat (the systemd watchdog)."""
        # No exception may escape a startup task: it would shut the whole server down.
        try:
            await self.list_configs()
        except Exception:
            log.exception("listing the run configs failed")
        self._on_ready()
        next_beat = time.monotonic() + 1.0
        while True:
            try:
                await self.publish()
                # By the clock, not by counting publishes: a busy box stretches each period, not the beat.
                if time.monotonic() >= next_beat:
                    await instance.write(instance.value + 1)
                    await self.list_configs()
                    self._on_beat()
                    next_beat = max(next_beat + 1.0, time.monotonic() + 0.5)
            except Exception:
                log.exception("publishing status failed")
            await async_lib.library.sleep(PUBLISH_PERIOD)

    def access_rights(self, data: ChannelData, hostname: str | None, username: str | None) -> AccessRights:
        """READ and WRITE where the access rules let this client write `data`'s PV, else READ alone."""
        pv = data.pvname.removeprefix(self.prefix)
        if self.access.may_write(pv, hostname, username):
            return AccessRights.READ | AccessRights.WRITE
        return AccessRights.READ

    async def list_configs(self) -> None:
        """Write CONFIGS when the configs folder's run configs changed (the first MAX_CONFIGS of them)."""
        names = config_names(self.runner.configs)[:MAX_CONFIGS] or [""]
        if names != self._shown.get("configs"):
            await self.configs.write(names, verify_value=False)
            self._shown["configs"] = names

    async def publish(self) -> None:
        """Copy the runner's status into the PVs: each new evaluation's sample, then whatever else changed."""
        st: RunStatus = self.runner.status()
        if self._shown.get("obj_unit") != st.obj_unit:
            for name in UNIT_PVS:
                pv = getattr(self, name)
                await pv.write_metadata(units=st.obj_unit[:7])  # DBR units: 8 bytes with the NUL
                await pv.field_inst.engineering_units.write(st.obj_unit[:15], verify_value=False)
            self._shown["obj_unit"] = st.obj_unit
        for sample in self._unwritten(st.samples):
            for name in PER_EVALUATION:
                value = _plain(getattr(sample, name))
                await getattr(self, name).write(value, timestamp=sample.t, verify_value=False)
                self._shown[name] = value
            msg = clip(hide_paths(sample.msg))
            if msg and _changed(self._shown.get("msg"), msg):
                await self.msg.write(msg, timestamp=sample.t, verify_value=False)
                self._shown["msg"] = msg
            self._last_sample = sample
        values = {name: _served(getattr(st, name), pv.kind) for name, pv in SHOWN.items()}
        values |= {"msg": clip(hide_paths(st.msg)), "dry_run": st.dry_run,
                   "last_refusal": clip(hide_paths(st.last_refusal), REFUSAL_SIZE)}
        for name, value in values.items():
            if _changed(self._shown.get(name), value):
                await getattr(self, name).write(value, verify_value=False)
                self._shown[name] = value
        if self._shown.get("state") != st.state:
            severity = AlarmSeverity.MAJOR_ALARM if st.state == "FAULT" else AlarmSeverity.NO_ALARM
            status = AlarmStatus.STATE if st.state == "FAULT" else AlarmStatus.NO_ALARM
            await self.state.write(st.state, severity=severity, status=status, verify_value=False)
            self._shown["state"] = st.state
        if self._shown.get("unrestored") != st.unrestored:
            severity = AlarmSeverity.MINOR_ALARM if st.unrestored else AlarmSeverity.NO_ALARM
            status = AlarmStatus.STATE if st.unrestored else AlarmStatus.NO_ALARM
            await self.unrestored.write(st.unrestored, severity=severity, status=status, verify_value=False)
            self._shown["unrestored"] = st.unrestored


    def _unwritten(self, samples: tuple[Sample, ...]) -> tuple[Sample, ...]:
        """The samples after the last one written (all of them for a run just (re)started)."""
        last = self._last_sample
        return samples[samples.index(last) + 1:] if last is not None and last in samples else samples


def _read_only(hostname: str | None, username: str | None) -> AccessRights:
    return AccessRights.READ


def _plain(value: object) -> object:
    return list(value) if isinstance(value, tuple) else value


# An absolute path: "/" not after a word character, ".", ":" or "/" (so not "a/b", "1/2", "http://h/p").
_ABSOLUTE_PATH = re.compile(r"(?<![\w.:/])(?:/[^\s/'\"]+)+/?")


def hide_paths(text: str) -> str:
    """``text`` with each absolute path cut to its last part: CA clients learn no file system layout."""
    return _ABSOLUTE_PATH.sub(lambda m: m.group().rstrip("/").rsplit("/", 1)[-1], text)


def _changed(old: object, new: object) -> bool:
    if isinstance(new, float) and isinstance(old, float):
        return not (old == new or (math.isnan(old) and math.isnan(new)))
    if isinstance(new, list) and isinstance(old, list):  # a waveform with NaN (a constraint not measured)
        return len(old) != len(new) or any(_changed(a, b) for a, b in zip(old, new))
    return old != new
