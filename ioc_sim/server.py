"""The caproto soft-IOC that serves a :class:`~service.machine.sim.SimMachine` over Channel Access.

The machine's PVs depend on the model, so the IOC's ``PVGroup`` class is generated from the simulated
machine's channels (:func:`make_ioc`); the simulator's own PVs are a fixed subgroup, ``SIM:<MACHINE>:``.

Every PV whose alarm matters has its own ``alarm_group`` (caproto shares one alarm between the PVs of
a group otherwise). Setpoints are ``ao`` records: their ``.DRVL``/``.DRVH`` (and ``.LOPR``/``.HOPR``)
are the limits a put is checked against, and a put outside them is refused (caproto answers with an
error and raises the setpoint's alarm to MAJOR/WRITE until the next accepted put); with
``SIM:<MACHINE>:CLAMP`` On, such a put is clamped to the limit and succeeds, and a limit moved past the
setpoint drags it along, as an EPICS base ao record does.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Mapping

import structlog
from caproto import AlarmSeverity, AlarmStatus, ChannelType
from caproto.server import PVGroup, PvpropertyDouble, PvpropertyString, SubGroup, pvproperty
from caproto.server.server import PVGroupMeta

from models.base import Channel, MachineModel
from models.registry import MachineEntry
from service.ca_server import serve as serve_ca
from service.machine.sim import SimMachine, SimSettings

log = structlog.get_logger(__name__)

MAX_HANG_S = 60.0


def _on(value) -> bool:
    return value in (True, 1, "On")


class SimControlGroup(PVGroup):
    """``SIM:<MACHINE>:`` — the simulator's controls: faults, noise, reset and an update counter."""

    tick = pvproperty(name="TICK", value=0, read_only=True, doc="counts the IOC's updates (scan)")
    reset = pvproperty(name="RESET", value=0, doc="write 1: setpoints to defaults, faults cleared, noise as configured")
    invalid = pvproperty(name="FAULT:INVALID", value=False, doc="On: every output has INVALID severity")
    nan = pvproperty(name="FAULT:NAN", value=False, doc="On: every output reads NaN (no alarm)")
    beam_loss = pvproperty(name="FAULT:BEAM_LOSS", value=False, doc="On: intensity outputs collapse, MAJOR/LOLO")
    stuck = pvproperty(
        name="FAULT:STUCK", value="", dtype=PvpropertyString, doc="setpoint name whose readback sticks; '' frees all"
    )
    hang = pvproperty(
        name="FAULT:HANG", value=0.0, lower_ctrl_limit=0.0, upper_ctrl_limit=MAX_HANG_S, units="s",
        doc="write N: the IOC stops answering for N seconds, then comes back",
    )
    output_noise = pvproperty(name="NOISE:OUTPUT", value=0.0, precision=4, doc="relative rms output noise")
    readback_noise = pvproperty(name="NOISE:READBACK", value=0.0, precision=6, doc="rms readback noise / range")
    slew = pvproperty(name="SLEW", value=0.0, precision=3, units="1/s", doc="readback slew, ranges per second")
    clamp = pvproperty(name="CLAMP", value=False, doc="On: clamp puts at DRVL/DRVH (EPICS ao), not refuse")
    drift_time = pvproperty(name="DRIFT:ELAPSED", value=0.0, read_only=True, precision=1, units="s")

    @property
    def machine(self) -> SimMachine:
        return self.parent.machine

    @tick.startup
    async def tick(self, instance, async_lib):
        await self.parent.run(async_lib)

    @reset.putter
    async def reset(self, instance, value):
        if value:
            await self.parent.reset()
        return 0

    @invalid.putter
    async def invalid(self, instance, value):
        self.machine.faults.invalid = _on(value)
        log.warning("fault", fault="invalid", on=_on(value))

    @nan.putter
    async def nan(self, instance, value):
        self.machine.faults.nan = _on(value)
        log.warning("fault", fault="nan", on=_on(value))

    @beam_loss.putter
    async def beam_loss(self, instance, value):
        self.machine.faults.beam_loss = _on(value)
        log.warning("fault", fault="beam_loss", on=_on(value))

    @stuck.putter
    async def stuck(self, instance, value):
        name = value.removeprefix(self.parent.prefix)
        if name:
            self.machine.stick(name)  # KeyError for an unknown name: the put is refused
        else:
            self.machine.faults.stuck.clear()
        log.warning("fault", fault="stuck", setpoint=name or None)

    @hang.putter
    async def hang(self, instance, value):
        if value > 0:
            # After the put's reply has gone out, block the event loop: nothing answers, as with an
            # IOC whose CPU is taken. Requests queue up and are served when it comes back.
            asyncio.get_running_loop().call_later(0.05, self.parent.freeze, value)
        return value

    @output_noise.putter
    async def output_noise(self, instance, value):
        self.parent.update_settings(output_noise=value)

    @readback_noise.putter
    async def readback_noise(self, instance, value):
        self.parent.update_settings(readback_noise=value)

    @slew.putter
    async def slew(self, instance, value):
        self.parent.update_settings(slew=value)


def _precision(channel: Channel) -> int:
    """Digits after the point: four significant ones of the range, or of the default where the range is
    unbounded or a single value (a lab model's output without a range)."""
    span = channel.high - channel.low
    if not (math.isfinite(span) and span > 0):
        span = abs(channel.default) or 1.0
    return max(0, 3 - math.floor(math.log10(span)))


def _limits(channel: Channel) -> tuple[float, float]:
    """The range as EPICS limits: an unbounded one is (0, 0), EPICS' "no limits" (clients autoscale; a
    put is checked by the simulated machine itself)."""
    bounded = math.isfinite(channel.low) and math.isfinite(channel.high)
    return (channel.low, channel.high) if bounded else (0.0, 0.0)


async def _put_setpoint(group: SimIoc, instance, value: float) -> float:
    name = instance.pvname.removeprefix(group.prefix)
    old = group.machine.put(name, value)  # ValueError: refused, value unchanged
    log.info("put", pv=name, old=old, new=float(value))
    await group.publish_trims()  # the trim starts with the put, before the next scan
    return value


class _Setpoint(PvpropertyDouble):
    """An ao setpoint whose drive limits are its control limits, which caproto checks every put
    against; with CLAMP On a put beyond them is first clamped to them, as EPICS base does."""

    def clamped(self, value: float) -> float:
        low, high = self.lower_ctrl_limit, self.upper_ctrl_limit
        return min(max(value, low), high) if low < high and _on(self.group.sim.clamp.value) else value

    async def verify_value(self, value):
        return await super().verify_value(self.clamped(value))


async def _get_drvh(fields, instance):
    return fields.parent.upper_ctrl_limit


async def _get_drvl(fields, instance):
    return fields.parent.lower_ctrl_limit


async def _put_drvh(fields, instance, value):
    await _move_limits(fields.parent, upper_ctrl_limit=value)


async def _put_drvl(fields, instance, value):
    await _move_limits(fields.parent, lower_ctrl_limit=value)


async def _move_limits(setpoint: PvpropertyDouble, **limits: float) -> None:
    await setpoint.write_metadata(**limits)
    # a clamping record drags its value along at once (a read-only setpoint is no _Setpoint: none to drag)
    if isinstance(setpoint, _Setpoint) and setpoint.clamped(setpoint.value) != setpoint.value:
        await setpoint.write(setpoint.clamped(setpoint.value))


class SimIoc(PVGroup):
    """Base of the generated IOC classes: the scan loop, reset, freeze and settings."""

    def __init__(
        self,
        *args,
        machine: SimMachine,
        entry: MachineEntry,
        species: str | None = None,
        species_models: Mapping[str, MachineModel] | None = None,
        scan_period: float = 0.1,
        **kwargs,
    ):
        self.machine = machine
        self.entry = entry
        self.start_species = species  # what the machine's model is, and what a reset returns to
        self.species_models = dict(species_models or {})
        self.scan_period = scan_period
        super().__init__(*args, **kwargs)
        n = len(machine.inputs)
        self.setpoint_pvs = {i: getattr(self, f"sp{i}") for i in range(n) if hasattr(self, f"sp{i}")}
        self.readback_pvs = {i: getattr(self, f"rb{i}") for i in range(n) if hasattr(self, f"rb{i}")}
        self.trim_pvs = {i: getattr(self, f"trim{i}") for i in range(n) if hasattr(self, f"trim{i}")}
        self.output_pvs = {c.name: getattr(self, f"out{j}") for j, c in enumerate(machine.model.outputs)}
        self._updates = 0

    # --- the scan ------------------------------------------------------------------------------

    async def run(self, async_lib) -> None:
        """Update readbacks and outputs every ``scan_period``. No exception may escape: it would end
        the server. A failing update is logged once, and again when it recovers."""
        try:
            await self.publish_settings()
            await self.publish()
        except Exception:
            log.exception("startup failed; the IOC keeps serving and retries at the next update")
        last, failing = time.monotonic(), False
        while True:
            await async_lib.library.sleep(self.scan_period)
            now = time.monotonic()
            try:
                self.machine.step(now - last)
                await self.publish()
            except Exception:
                if not failing:
                    log.exception("update failed")
                failing = True
            else:
                if failing:
                    log.info("update recovered")
                failing = False
            last = now

    async def publish(self) -> None:
        machine, stamp = self.machine, time.time()
        for i, pv in self.readback_pvs.items():
            await pv.write(float(machine.readbacks[i]), verify_value=False, timestamp=stamp)
        await self.publish_trims()
        for name, reading in machine.outputs().items():
            await self.output_pvs[name].write(
                reading.value,
                verify_value=False,
                timestamp=stamp,
                status=AlarmStatus(reading.status),
                severity=AlarmSeverity(reading.severity),
            )
        await self.sim.drift_time.write(machine.model.elapsed, verify_value=False)
        self._updates += 1
        await self.sim.tick.write(self._updates, verify_value=False)

    async def publish_trims(self) -> None:
        moving = self.machine.moving()
        for i, pv in self.trim_pvs.items():
            if pv.value != int(moving[i]):
                await pv.write(int(moving[i]), verify_value=False)

    async def publish_settings(self) -> None:
        s, f = self.machine.settings, self.machine.faults
        for pv, value in [
            (self.sim.output_noise, s.output_noise),
            (self.sim.readback_noise, s.readback_noise),
            (self.sim.slew, s.slew or 0.0),
            (self.sim.invalid, "On" if f.invalid else "Off"),
            (self.sim.nan, "On" if f.nan else "Off"),
            (self.sim.beam_loss, "On" if f.beam_loss else "Off"),
            (self.sim.stuck, ""),
            (self.sim.hang, 0.0),
            (self.sim.clamp, "Off"),
        ]:
            await pv.write(value, verify_value=False)

    # --- simulator controls --------------------------------------------------------------------

    async def reset(self) -> None:
        if self.start_species:
            await self.set_species(self.start_species)
            await self.species.write(self.start_species, verify_value=False)
        self.machine.reset()
        for i, pv in self.setpoint_pvs.items():
            low, high = _limits(self.machine.inputs[i].channel)
            await pv.write(
                float(self.machine.setpoints[i]),
                verify_value=False,
                status=AlarmStatus.NO_ALARM,
                severity=AlarmSeverity.NO_ALARM,
                upper_ctrl_limit=high,  # undo any change of .DRVH/.DRVL
                lower_ctrl_limit=low,
            )
        await self.publish_settings()
        await self.publish()
        log.info("reset")

    async def set_species(self, species: str) -> None:
        self.machine.set_model(self.species_models[species])
        log.info("species", species=species)

    def update_settings(self, **changes) -> None:
        """Change noise or slew (0: instant); invalid values raise (pydantic) and the put is refused."""
        if changes.get("slew") == 0:
            changes["slew"] = None
        self.machine.settings = SimSettings.model_validate({**self.machine.settings.model_dump(), **changes})
        log.info("settings", **changes)

    def freeze(self, seconds: float) -> None:
        log.warning("fault", fault="hang", seconds=seconds)
        time.sleep(seconds)  # deliberately blocks the event loop: the IOC answers nothing meanwhile
        log.warning("fault cleared", fault="hang")
        asyncio.get_running_loop().create_task(self.sim.hang.write(0.0, verify_value=False))


async def _put_species(group: SimIoc, instance, value: str) -> str:
    await group.set_species(value)
    return value


def make_ioc(
    machine: SimMachine,
    entry: MachineEntry,
    *,
    prefix: str = "",
    species: str | None = None,
    species_models: Mapping[str, MachineModel] | None = None,
    scan_period: float = 0.1,
) -> SimIoc:
    """An IOC serving ``machine`` under ``prefix``. ``species_models`` back the SPECIES selector;
    ``species`` is the one ``machine`` starts with."""
    body: dict[str, object] = {}
    for i, p in enumerate(machine.inputs):
        c = p.channel
        low, high = _limits(c)
        common = dict(dtype=float, value=c.default, precision=_precision(c), units=c.unit, doc=c.description or c.name)
        if p.readback is None:  # measured only: one read-only PV
            body[f"in{i}"] = pvproperty(name=p.setpoint, read_only=True, alarm_group=p.setpoint, **common)
            continue
        setpoint = pvproperty(
            name=p.setpoint,
            record="ao",
            read_only=not p.writable,
            put=_put_setpoint if p.writable else None,
            alarm_group=p.setpoint,
            upper_ctrl_limit=high,
            lower_ctrl_limit=low,
            **{**common, "dtype": _Setpoint if p.writable else float},
        )
        setpoint.fields.drive_high_limit.getter(_get_drvh)
        setpoint.fields.drive_low_limit.getter(_get_drvl)
        setpoint.fields.drive_high_limit.putter(_put_drvh)
        setpoint.fields.drive_low_limit.putter(_put_drvl)
        body[f"sp{i}"] = setpoint
        body[f"rb{i}"] = pvproperty(
            name=p.readback,
            read_only=True,
            alarm_group=p.readback,
            upper_disp_limit=high,
            lower_disp_limit=low,
            **common,
        )
        if p.trim:
            body[f"trim{i}"] = pvproperty(
                name=p.trim, value=0, read_only=True, alarm_group=p.trim, doc="non-zero while the magnet trims"
            )
    for j, c in enumerate(machine.model.outputs):
        low, high = _limits(c)
        body[f"out{j}"] = pvproperty(
            name=c.name,
            value=c.default,
            read_only=True,
            alarm_group=c.name,
            precision=_precision(c),
            units=c.unit,
            upper_disp_limit=high,
            lower_disp_limit=low,
            doc=c.description or c.name,
        )
    sim_prefix = f"SIM:{entry.name.upper()}:"
    if entry.species:
        body["species"] = pvproperty(
            name=f"{sim_prefix}SPECIES",
            dtype=ChannelType.ENUM,
            enum_strings=entry.species,
            value=species or entry.species[0],
            put=_put_species,
            doc="ion species the machine delivers",
        )
    body["sim"] = SubGroup(SimControlGroup, prefix=sim_prefix)
    cls = PVGroupMeta(f"{entry.name.title()}Ioc", (SimIoc,), body)
    return cls(
        prefix, machine=machine, entry=entry, species=species, species_models=species_models, scan_period=scan_period
    )


def serve(pvdb, pva: bool = False, screens: Mapping[str, tuple[str, str]] | None = None,
          screen_pixel: float = 25.0) -> None:
    """Serve ``pvdb`` until interrupted (SIGINT, or SIGTERM made to raise KeyboardInterrupt); `pva`: over
    PV Access too, on EPICS_PVAS_INTF_ADDR_LIST's interfaces (loopback when it is unset), with a simulated
    screen camera per `screens` entry (ioc_sim.screen)."""
    beside = None
    if pva:
        import os

        from ioc_sim.screen import ScreenMirror
        from service.pva_mirror import mirror_forever

        interfaces = os.environ.get("EPICS_PVAS_INTF_ADDR_LIST", "").split() or ["127.0.0.1"]

        def beside():
            return mirror_forever(lambda loop: ScreenMirror(pvdb, loop, interfaces, screens or {}, screen_pixel))
    try:
        serve_ca(pvdb, beside=beside)
    except KeyboardInterrupt:
        pass
