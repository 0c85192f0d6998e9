"""The simulated IOC's scan: an exception in one update is reported and the scan goes on."""

from __future__ import annotations

import asyncio
from types import SimpleNamespace

import torch

from ioc_sim.server import make_ioc
from models.registry import MachineEntry
from service.machine.sim import SimMachine, SimSettings
from tests.service.machine.toy import Linear


class FailsOnce(Linear):
    """Raises on its second evaluation, as a broken surrogate or a torch error would."""

    calls = 0

    def forward(self, x):
        FailsOnce.calls += 1
        if FailsOnce.calls == 2:
            raise RuntimeError("boom")
        return super().forward(x)


def test_an_exception_in_an_update_is_reported_and_the_scan_goes_on(capsys):
    machine = SimMachine(FailsOnce(), settings=SimSettings(output_noise=0.0, readback_noise=0.0, slew=0.05))
    ioc = make_ioc(machine, MachineEntry("test", simulator="tests.service.machine.toy:Linear"), scan_period=0.01)
    machine.put("a", 5.0)  # moving for 4 s: every update evaluates the model

    async def run_briefly():
        # until the scan has gone on past the failure (logging its traceback may take a while on a busy box)
        task = asyncio.create_task(ioc.run(SimpleNamespace(library=asyncio)))
        for _ in range(500):
            await asyncio.sleep(0.01)
            if FailsOnce.calls > 5 and ioc.sim.tick.value >= 3:
                break
        task.cancel()

    asyncio.run(run_briefly())
    assert FailsOnce.calls > 5  # it went on after the failure
    assert ioc.sim.tick.value >= 3
    captured = capsys.readouterr()
    assert "update failed" in captured.out + captured.err
    assert torch.isfinite(torch.tensor(ioc.output_pvs["y0"].value))
