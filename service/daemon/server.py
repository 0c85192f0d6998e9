"""The run-control PVs, served with caproto (the README's table lists them).

Put handlers only ask the Runner (a quick check under a lock); a 10 Hz task copies the Runner's
status into the PVs, and a 1 Hz heartbeat feeds the systemd watchdog. Nothing here blocks.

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
from collections.abc import Callable
from typing import ClassVar

import structlog
from caproto import AccessRights, AlarmSeverity, AlarmStatus, ChannelData, ChannelType, Forbidden
from caproto.server import PVGroup, pvproperty

from service.daemon.access import AccessRules, loopback_only
from service.daemon.runner import COMMANDS, STATES, Runner, RunStatus

log = structlog.get_logger(__name__)

MAX_VARS = 128  # length of the VAR_* waveforms: fel73 tunes 73 quads
PUBLISH_PERIOD = 0.1


def _ro_double(name: str, doc: str, **kw) -> pvproperty:
    return pvproperty(name=name, value=math.nan, read_only=True, doc=doc, precision=6, **kw)


def _ro_wave(name: str, doc: str) -> pvproperty:
    return pvproperty(name=name, value=[], dtype=float, max_length=MAX_VARS, read_only=True, doc=doc)


class WriteRefused(Forbidden):
    """A write from a client the access rules do not let write this PV."""


class RefusalFilter(logging.Filter):
    """caproto logs a refused write as an error with a traceback; the daemon has logged it once already."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (record.exc_info and isinstance(record.exc_info[1], WriteRefused))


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

    async def auth_write(self, hostname, username, data, data_type, metadata, **kwargs):
        if AccessRights.WRITE not in self.check_access(hostname, username):
            log.warning("write refused", pv=self.pvname, host=hostname, user=username)
            raise WriteRefused(f"{self.pvname}: no write access for {username} on {hostname}")
        log.info("pv write", pv=self.pvname, host=hostname, user=username)
        # The put handler runs inside: its log lines (the runner's "command") name the client too.
        with structlog.contextvars.bound_contextvars(host=hostname, user=username):
            try:
                return await super().auth_write(hostname, username, data, data_type, metadata, **kwargs)
            except Exception as err:  # e.g. a CMD value that is no command: refused by caproto before our putter
                self.group.runner.refuse(self.pvname.removeprefix(self.group.prefix), f"{type(err).__name__}: {err}")
                raise


class RunControl(PVGroup):
    # Every writable PV's data class asks access_rights(); read-only ones stay read-only for everyone.
    type_map: ClassVar[dict] = {
        dtype: type(f"Guarded{cls.__name__}", (_Guarded, cls), {}) for dtype, cls in PVGroup.type_map.items()
    }

    cmd = pvproperty(name="CMD", value="NONE", enum_strings=COMMANDS, dtype=ChannelType.ENUM,
                     doc="momentary command; check CMD_SEQ to see it was accepted")
    cmd_seq = pvproperty(name="CMD_SEQ", value=0, read_only=True, doc="increments on every accepted command")
    config = pvproperty(name="CONFIG", value="", dtype=ChannelType.STRING, string_encoding="utf-8",
                        doc="run config name to START")
    target_run = pvproperty(name="TARGET_RUN", value="", dtype=ChannelType.STRING, string_encoding="utf-8",
                            doc="run id (or prefix) for RESUME/RESTORE; empty: the latest run")
    state = pvproperty(name="STATE", value="IDLE", enum_strings=STATES, dtype=ChannelType.ENUM, read_only=True,
                       alarm_group="state", doc="FAULT is MAJOR")
    msg = pvproperty(name="MSG", value="", max_length=256, string_encoding="utf-8", read_only=True,
                     alarm_group="msg", doc="status line, and the reason for a refused command")
    last_refusal = pvproperty(name="LAST_REFUSAL", value="", max_length=256, string_encoding="utf-8", read_only=True,
                              doc="the latest refused command and why; stays until the next command")
    unrestored = pvproperty(name="UNRESTORED", value="", dtype=ChannelType.STRING, read_only=True,
                            alarm_group="unrestored",
                            doc="a run that may have left the machine away from its snapshot (MINOR), until an "
                                "operator acts")
    step = pvproperty(name="STEP", value=0, read_only=True)
    max_steps = pvproperty(name="MAX_STEPS", value=0, read_only=True)
    obj = _ro_double("OBJ", "last objective")
    obj_best = _ro_double("OBJ_BEST", "best objective so far")
    var_names = pvproperty(name="VAR_NAMES", value=[""], dtype=ChannelType.STRING, max_length=MAX_VARS, read_only=True)
    var_values = _ro_wave("VAR_VALUES", "variables at the last evaluation")
    var_best = _ro_wave("VAR_BEST", "variables at the best evaluation")
    var_initial = _ro_wave("VAR_INITIAL", "variables at the start (the snapshot)")
    prior_w = _ro_double("PRIOR_W", "prior weight used for the next suggestion")
    prior_r = _ro_double("PRIOR_R", "Pearson r of prior vs measurements")
    prior_mae = _ro_double("PRIOR_MAE", "mean |measurement − prior|")
    step_time = _ro_double("STEP_TIME", "engine compute time of the last suggestion", units="s")
    run_id = pvproperty(name="RUN_ID", value="", dtype=ChannelType.STRING, read_only=True)
    heartbeat = pvproperty(name="HEARTBEAT", value=0, read_only=True, doc="+1 per second")
    dry_run = pvproperty(
        name="DRY_RUN", value=False, doc="On: compute and log, never write (set while no run is active)"
    )

    def __init__(
        self,
        *args,
        runner: Runner,
        access: AccessRules | None = None,
        on_ready: Callable[[], None] = lambda: None,
        on_beat: Callable[[], None] = lambda: None,
        **kwargs,
    ):
        super().__init__(*args, **kwargs)
        self.runner = runner
        self.access = access or loopback_only()
        self._on_ready = on_ready
        self._on_beat = on_beat
        self._shown: dict[str, object] = {}

    @cmd.putter
    async def cmd(self, instance, value):
        if value != "NONE":
            # A START waits for its run's checks (the prior loads, the machine answers): in a thread, so
            # that the server goes on answering; the put completes once the command is decided.
            # (in this task's context: the runner's "command" log line names the client)
            command = functools.partial(self.runner.command, value, self.config.value, self.target_run.value)
            await asyncio.get_running_loop().run_in_executor(None, contextvars.copy_context().run, command)
            await self.publish()
        return "NONE"

    @dry_run.putter
    async def dry_run(self, instance, value):
        on = value in (True, 1, "On")
        ok, _ = self.runner.set_dry_run(on)
        await self.publish()
        return on if ok else self.runner.status().dry_run

    @heartbeat.startup
    async def heartbeat(self, instance, async_lib):
        # No exception may escape a startup task: it would shut the whole server down.
        ticks = 0
        self._on_ready()
        while True:
            try:
                await self.publish()
                ticks += 1
                if ticks % round(1 / PUBLISH_PERIOD) == 0:
                    await instance.write(instance.value + 1)
                    self._on_beat()
            except Exception:
                log.exception("publishing status failed")
            await async_lib.library.sleep(PUBLISH_PERIOD)

    def access_rights(self, data, hostname: str | None, username: str | None) -> AccessRights:
        pv = data.pvname.removeprefix(self.prefix)
        if self.access.may_write(pv, hostname, username):
            return AccessRights.READ | AccessRights.WRITE
        return AccessRights.READ

    async def publish(self) -> None:
        """Copy the runner's status into the PVs that changed."""
        st: RunStatus = self.runner.status()
        values = {
            "cmd_seq": st.cmd_seq, "msg": hide_paths(st.msg)[:255], "step": st.step, "max_steps": st.max_steps,
            "obj": st.obj, "obj_best": st.obj_best, "var_names": st.var_names or [""], "var_values": st.var_values,
            "var_best": st.var_best, "var_initial": st.var_initial, "prior_w": st.prior_w, "prior_r": st.prior_r,
            "prior_mae": st.prior_mae, "step_time": st.step_time, "run_id": st.run_id[:39], "dry_run": st.dry_run,
            "last_refusal": hide_paths(st.last_refusal)[:255],
        }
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


# An absolute path: "/" not after a word character, ".", ":" or "/" (so not "a/b", "1/2", "http://h/p").
_ABSOLUTE_PATH = re.compile(r"(?<![\w.:/])(?:/[^\s/'\"]+)+/?")


def hide_paths(text: str) -> str:
    """``text`` with each absolute path cut to its last part: CA clients learn no file system layout."""
    return _ABSOLUTE_PATH.sub(lambda m: m.group().rstrip("/").rsplit("/", 1)[-1], text)


def _changed(old: object, new: object) -> bool:
    if isinstance(new, float) and isinstance(old, float):
        return not (old == new or (math.isnan(old) and math.isnan(new)))
    return old != new
