"""A real EPICS base IOC for the tests: pythonSoftIOC (EPICS base, through epicscorelibs) serving one of
Heron's registry machines the way an accelerator's IOC does.

Per tunable input an ao setpoint with the channel's range as its drive limits (DRVL/DRVH: the record
clamps a put to them, and serves them as the CA control limits), EGU and PREC, and an ai readback (SLAC
naming) that slews towards it; per measured input an ai at its default; per model output an ai computed
from the readbacks every tick, with optional HIGH/HIHI alarm limits (MINOR/MAJOR). Killing the process
is an IOC going away; starting it again is the reboot, with the defaults restored.

    python -m tests.epics_base_ioc --machine injector [--slew 5] [--alarm OTRS:IN20:571:XRMS=2000,5000]
"""

from __future__ import annotations

import argparse
import math

import torch
from softioc import asyncio_dispatcher, builder, softioc

from models.registry import machine
from service.naming import default_readback

TICK_S = 0.05


def _alarm(text: str) -> tuple[str, tuple[float, float]]:
    name, limits = text.rsplit("=", 1)
    high, hihi = (float(v) for v in limits.split(","))
    return name, (high, hihi)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--machine", default="injector", help="a registry machine; its served model gives the outputs")
    parser.add_argument("--slew", type=float, default=5.0, help="readback slew rate, units per second")
    parser.add_argument("--alarm", type=_alarm, action="append", default=[], metavar="OUTPUT=HIGH,HIHI",
                        help="alarm limits of an output (MINOR above HIGH, MAJOR above HIHI); repeatable")
    args = parser.parse_args(argv)
    entry = machine(args.machine)
    model = entry.served_model()
    alarms = dict(args.alarm)
    torch.set_num_threads(1)

    dispatcher = asyncio_dispatcher.AsyncioDispatcher()
    setpoints, readbacks = {}, {}
    for c in model.inputs:
        record = dict(initial_value=c.default, EGU=c.unit, PREC=6)
        if c.name in entry.read_only_inputs or c.low == c.high:
            readbacks[c.name] = builder.aIn(c.name, **record)
            continue
        setpoints[c.name] = builder.aOut(c.name, DRVL=c.low, DRVH=c.high, **record)
        readbacks[c.name] = builder.aIn(default_readback(c.name), **record)
    outputs = {}
    for o in model.outputs:
        high, hihi = alarms.get(o.name, (None, None))
        limits = {} if high is None else dict(HIGH=high, HIHI=hihi, HSV="MINOR", HHSV="MAJOR")
        outputs[o.name] = builder.aIn(o.name, initial_value=0.0, EGU=o.unit, PREC=6, **limits)
    builder.LoadDatabase()
    softioc.iocInit(dispatcher)

    async def tick() -> None:
        import asyncio

        step = args.slew * TICK_S
        while True:
            for name, sp in setpoints.items():
                rb = readbacks[name]
                gap = sp.get() - rb.get()
                if gap:
                    rb.set(rb.get() + math.copysign(min(abs(gap), step), gap))
            x = torch.tensor([[readbacks[c.name].get() for c in model.inputs]], dtype=torch.float64)
            with torch.no_grad():
                y = model(x)[0]
            for o, value in zip(model.outputs, y.tolist()):
                outputs[o.name].set(value)
            await asyncio.sleep(TICK_S)

    dispatcher(tick)
    softioc.non_interactive_ioc()


if __name__ == "__main__":
    main()
