"""The simulated machine in-process: slewing magnets, noise, alarms, faults, drift, the Machine interface."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from models.mismatch import Mismatch
from service.machine import Severity, Status
from service.machine.sim import BEAM_LOSS_RESIDUAL, SimMachine, SimSettings
from tests.service.machine.toy import Linear

QUIET = SimSettings(output_noise=0.0, readback_noise=0.0, slew=0.5)


def test_a_setpoint_is_reached_at_the_slew_rate():
    machine = SimMachine(Linear(), settings=QUIET)  # range 20: 10 units per second
    machine.put("a", 6.0)
    machine.step(0.2)
    assert machine.readbacks[0] == pytest.approx(3.0)
    assert machine.moving().tolist() == [True, False]
    machine.step(1.0)
    assert machine.readbacks[0] == 6.0 and not machine.moving().any()


def test_outputs_are_the_model_at_the_readbacks_not_the_setpoints():
    machine = SimMachine(Linear(), settings=QUIET)
    machine.put("a", 6.0)
    machine.step(0.2)  # a is at 3
    assert machine.outputs()["y1"].value == pytest.approx(9.0)


@pytest.mark.parametrize("value", [10.5, -11.0, math.nan, math.inf])
def test_a_put_outside_the_range_is_refused_and_changes_nothing(value):
    machine = SimMachine(Linear(), settings=QUIET)
    with pytest.raises(ValueError, match=r"a: .* is outside \[-10.0, 10.0\]"):
        machine.put("a", value)
    assert machine.setpoints[0] == 1.0


def test_read_only_and_unknown_inputs_refuse_puts():
    machine = SimMachine(Linear(), read_only_inputs={"b"})
    with pytest.raises(ValueError, match="b is read-only"):
        machine.put("b", 0.0)
    with pytest.raises(KeyError, match="'c' is not an input"):
        machine.put("c", 0.0)


def test_noise_has_the_configured_size_and_is_reproducible_from_the_seed():
    settings = SimSettings(output_noise=0.02, readback_noise=1e-3, seed=3)
    machine = SimMachine(Linear(), settings=settings)
    ys, rbs = [], []
    for _ in range(2000):
        machine.step(0.1)
        ys.append(machine.outputs()["y0"].value)
        rbs.append(machine.readbacks[0])
    # 2000 samples estimate σ to ±1.6 %; the bands are 5 of those.
    assert np.std(ys) / np.mean(ys) == pytest.approx(0.02, rel=0.08)
    assert np.std(rbs) == pytest.approx(1e-3 * 20, rel=0.08)
    machine.reset()
    machine.step(0.1)
    assert machine.outputs()["y0"].value == ys[0]


def test_faults_and_their_alarms():
    machine = SimMachine(Linear(), settings=QUIET, beam_loss_outputs={"y1"})
    machine.faults.beam_loss = True
    out = machine.outputs()
    assert out["y1"].value == pytest.approx(3.0 * BEAM_LOSS_RESIDUAL)
    assert (out["y1"].severity, out["y1"].status) == (Severity.MAJOR, Status.LOLO)
    assert out["y0"].severity == Severity.NO_ALARM
    machine.faults.nan = True
    assert all(math.isnan(r.value) and r.severity != Severity.INVALID for r in machine.outputs().values())
    machine.faults.invalid = True
    assert {r.severity for r in machine.outputs().values()} == {Severity.INVALID}
    machine.reset()
    assert all(math.isfinite(r.value) and r.severity == Severity.NO_ALARM for r in machine.outputs().values())


def test_outputs_outside_the_models_range_are_minor():
    machine = SimMachine(Linear(), settings=QUIET, mismatch=Mismatch(output_offset={"y0": 100.0, "y1": -110.0}))
    y0, y1 = machine.outputs()["y0"], machine.outputs()["y1"]  # 105 and -107, the range is ±100
    assert (y0.severity, y0.status) == (Severity.MINOR, Status.HIGH)
    assert (y1.severity, y1.status) == (Severity.MINOR, Status.LOW)
    assert SimMachine(Linear(), settings=QUIET).outputs()["y0"].severity == Severity.NO_ALARM


class NanAbove(Linear):
    def forward(self, x):
        y = super().forward(x)
        return torch.where(x[..., :1] > 5, torch.nan, y)


def test_a_nan_from_the_model_itself_is_invalid():
    machine = SimMachine(NanAbove(), settings=QUIET)
    assert machine.outputs()["y0"].severity == Severity.NO_ALARM
    machine.put("a", 6.0)
    machine.step(1.0)
    y0 = machine.outputs()["y0"]
    assert math.isnan(y0.value) and (y0.severity, y0.status) == (Severity.INVALID, Status.CALC)


def test_a_stuck_readback_and_its_magnet_stay_put():
    machine = SimMachine(Linear(), settings=QUIET)
    machine.stick("a")
    machine.put("a", 5.0)
    machine.step(5.0)
    assert machine.readbacks[0] == 1.0 and machine.moving()[0]
    machine.faults.stuck.clear()
    machine.step(5.0)
    assert machine.readbacks[0] == 5.0


def test_another_model_must_have_the_same_channels():
    machine = SimMachine(Linear())
    other = Linear()
    other.outputs = other.outputs[:1]
    with pytest.raises(ValueError, match="same inputs and outputs"):
        machine.set_model(other)


class Counting(Linear):
    calls = 0

    def forward(self, x):
        Counting.calls += 1
        return super().forward(x)


@pytest.mark.parametrize("drift, evaluations", [({}, 1), ({"input_drift": {"a": 0.01}}, 10)])
def test_at_rest_the_model_is_evaluated_once_unless_it_drifts(drift, evaluations):
    # The IOC's event loop must stay free for requests: a slow simulator should not run every scan.
    Counting.calls = 0
    machine = SimMachine(Counting(), settings=SimSettings(), mismatch=Mismatch(**drift))
    for _ in range(10):
        machine.step(0.1)
        machine.outputs()
    assert Counting.calls == evaluations
