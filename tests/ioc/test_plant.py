"""The simulated machine's state in-process (no Channel Access), and the IOC's scan surviving errors."""

from __future__ import annotations

import asyncio
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from ioc_sim.machines import MachineSpec
from ioc_sim.mismatch import Mismatch
from ioc_sim.plant import BEAM_LOSS_RESIDUAL, Plant, Severity, SimSettings, Status
from ioc_sim.server import build_ioc

from .linear import Linear

QUIET = SimSettings(output_noise=0.0, readback_noise=0.0, slew=0.5)


def test_a_setpoint_is_reached_at_the_slew_rate():
    plant = Plant(Linear(), settings=QUIET)  # range 20: 10 units per second
    plant.put("a", 6.0)
    plant.step(0.2)
    assert plant.readbacks[0] == pytest.approx(3.0)
    assert plant.moving().tolist() == [True, False]
    plant.step(1.0)
    assert plant.readbacks[0] == 6.0 and not plant.moving().any()


def test_outputs_are_the_model_at_the_readbacks_not_the_setpoints():
    plant = Plant(Linear(), settings=QUIET)
    plant.put("a", 6.0)
    plant.step(0.2)  # a is at 3
    assert plant.outputs()["y1"].value == pytest.approx(9.0)


@pytest.mark.parametrize("value", [10.5, -11.0, math.nan, math.inf])
def test_a_put_outside_the_range_is_refused_and_changes_nothing(value):
    plant = Plant(Linear(), settings=QUIET)
    with pytest.raises(ValueError, match=r"a: .* is outside \[-10.0, 10.0\]"):
        plant.put("a", value)
    assert plant.setpoints[0] == 1.0


def test_read_only_and_unknown_inputs_refuse_puts():
    plant = Plant(Linear(), read_only_inputs={"b"})
    with pytest.raises(ValueError, match="b is read-only"):
        plant.put("b", 0.0)
    with pytest.raises(KeyError, match="'c' is not an input"):
        plant.put("c", 0.0)


def test_noise_has_the_configured_size_and_is_reproducible_from_the_seed():
    settings = SimSettings(output_noise=0.02, readback_noise=1e-3, seed=3)
    plant = Plant(Linear(), settings=settings)
    ys, rbs = [], []
    for _ in range(2000):
        plant.step(0.1)
        ys.append(plant.outputs()["y0"].value)
        rbs.append(plant.readbacks[0])
    # 2000 samples estimate σ to ±1.6 %; the bands are 5 of those.
    assert np.std(ys) / np.mean(ys) == pytest.approx(0.02, rel=0.08)
    assert np.std(rbs) == pytest.approx(1e-3 * 20, rel=0.08)
    plant.reset()
    plant.step(0.1)
    assert plant.outputs()["y0"].value == ys[0]


def test_faults_and_their_alarms():
    plant = Plant(Linear(), settings=QUIET, beam_loss_outputs={"y1"})
    plant.faults.beam_loss = True
    out = plant.outputs()
    assert out["y1"].value == pytest.approx(3.0 * BEAM_LOSS_RESIDUAL)
    assert (out["y1"].severity, out["y1"].status) == (Severity.MAJOR, Status.LOLO)
    assert out["y0"].severity == Severity.NO_ALARM
    plant.faults.nan = True
    assert all(math.isnan(r.value) and r.severity != Severity.INVALID for r in plant.outputs().values())
    plant.faults.invalid = True
    assert {r.severity for r in plant.outputs().values()} == {Severity.INVALID}
    plant.reset()
    assert all(math.isfinite(r.value) and r.severity == Severity.NO_ALARM for r in plant.outputs().values())


def test_outputs_outside_the_models_range_are_minor():
    plant = Plant(Linear(), settings=QUIET, mismatch=Mismatch(output_offset={"y0": 100.0, "y1": -110.0}))
    y0, y1 = plant.outputs()["y0"], plant.outputs()["y1"]  # 105 and -107, the range is ±100
    assert (y0.severity, y0.status) == (Severity.MINOR, Status.HIGH)
    assert (y1.severity, y1.status) == (Severity.MINOR, Status.LOW)
    assert Plant(Linear(), settings=QUIET).outputs()["y0"].severity == Severity.NO_ALARM


class NanAbove(Linear):
    def forward(self, x):
        y = super().forward(x)
        return torch.where(x[..., :1] > 5, torch.nan, y)


def test_a_nan_from_the_model_itself_is_invalid():
    plant = Plant(NanAbove(), settings=QUIET)
    assert plant.outputs()["y0"].severity == Severity.NO_ALARM
    plant.put("a", 6.0)
    plant.step(1.0)
    y0 = plant.outputs()["y0"]
    assert math.isnan(y0.value) and (y0.severity, y0.status) == (Severity.INVALID, Status.CALC)


def test_a_stuck_readback_and_its_magnet_stay_put():
    plant = Plant(Linear(), settings=QUIET)
    plant.stick("a")
    plant.put("a", 5.0)
    plant.step(5.0)
    assert plant.readbacks[0] == 1.0 and plant.moving()[0]
    plant.faults.stuck.clear()
    plant.step(5.0)
    assert plant.readbacks[0] == 5.0


def test_another_model_must_have_the_same_channels():
    plant = Plant(Linear())
    other = Linear()
    other.outputs = other.outputs[:1]
    with pytest.raises(ValueError, match="same inputs and outputs"):
        plant.set_model(other)


class FailsOnce(Linear):
    """Raises on its second evaluation, as a broken surrogate or a torch error would."""

    calls = 0

    def forward(self, x):
        FailsOnce.calls += 1
        if FailsOnce.calls == 2:
            raise RuntimeError("boom")
        return super().forward(x)


def test_an_exception_in_an_update_is_reported_and_the_scan_goes_on(capsys):
    plant = Plant(FailsOnce(), settings=QUIET)
    ioc = build_ioc(plant, MachineSpec("test", frozenset(), frozenset()), scan_period=0.01)
    plant.put("a", 5.0)  # moving for 0.4 s: every update evaluates the model

    async def run_briefly():
        task = asyncio.create_task(ioc.run(SimpleNamespace(library=asyncio)))
        await asyncio.sleep(0.3)
        task.cancel()

    asyncio.run(run_briefly())
    assert FailsOnce.calls > 5  # it went on after the failure
    assert ioc.sim.tick.value >= 3
    captured = capsys.readouterr()
    assert "update failed" in captured.out + captured.err
    assert torch.isfinite(torch.tensor(ioc.output_pvs["y0"].value))


class Counting(Linear):
    calls = 0

    def forward(self, x):
        Counting.calls += 1
        return super().forward(x)


@pytest.mark.parametrize("drift, evaluations", [({}, 1), ({"input_drift": {"a": 0.01}}, 10)])
def test_at_rest_the_model_is_evaluated_once_unless_it_drifts(drift, evaluations):
    # The IOC's event loop must stay free for requests: a slow simulator should not run every scan.
    Counting.calls = 0
    plant = Plant(Counting(), settings=SimSettings(), mismatch=Mismatch(**drift))
    for _ in range(10):
        plant.step(0.1)
        plant.outputs()
    assert Counting.calls == evaluations
