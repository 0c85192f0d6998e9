import math
import time

import pytest

from service.expression import Expression
from service.machine import (
    AlarmFault,
    MeasurementFault,
    Reading,
    SettleTimeout,
    Severity,
    SimMachine,
    SimSettings,
    Status,
    WriteRefused,
)
from service.problem import Variable
from tests.service.machine.toy import Bowl, Scripted

EXPR = Expression("y", ["y"])


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_sim_machine_readback_slews_and_outputs_follow_the_readback():
    clock = Clock()
    m = SimMachine(Bowl(), settings=SimSettings(slew=0.25), clock=clock)  # range 4: 1 kG/s
    m.write({"A:BCTRL": 1.0, "B:BCTRL": 1.0}, "test")
    r = m.read(["A:BCTRL", "A:BACT", "Y"])
    assert r["A:BCTRL"].value == 1.0 and r["A:BACT"].value == 0.0 and r["Y"].value == pytest.approx(2.0)
    clock.t = 0.5
    r = m.read(["A:BACT", "Y"])
    assert r["A:BACT"].value == pytest.approx(0.5) and r["Y"].value == pytest.approx(0.5)
    clock.t = 2.0
    assert m.read(["Y"])["Y"].value == pytest.approx(0.0)


def test_sim_machine_refuses_out_of_range_and_fixed_writes():
    m = SimMachine(Bowl())
    with pytest.raises(WriteRefused, match="outside"):
        m.write({"A:BCTRL": 3.0}, "test")
    with pytest.raises(WriteRefused, match="read-only"):
        m.write({"C:BCTRL": 0.7}, "test")
    assert m.read(["A:BCTRL"])["A:BCTRL"].value == 0.0


def test_settle_waits_for_readbacks_and_times_out():
    m = SimMachine(Bowl(), settings=SimSettings(slew=2.5), clock=time.monotonic)  # 10 kG/s
    acts = [Variable(name=n, low=-2, high=2, atol=1e-3) for n in ("A:BCTRL", "B:BCTRL")]
    m.write({"A:BCTRL": 1.0, "B:BCTRL": -1.0}, "test")
    waited = m.settle(acts, timeout=2.0, poll=0.005)
    assert 0.08 <= waited < 1.0
    slow = SimMachine(Bowl(), settings=SimSettings(slew=0.0025), clock=time.monotonic)
    slow.write({"A:BCTRL": 1.0}, "test")
    with pytest.raises(SettleTimeout, match="A:BCTRL"):
        slow.settle(acts, timeout=0.05, poll=0.005)


def test_tolerance_is_max_of_atol_and_rtol():
    a = Variable(name="S", readback="R", low=-2, high=2, atol=0.01, rtol=0.1)
    assert a.settled(1.0, 1.09) and not a.settled(1.0, 1.11) and a.settled(0.0, 0.01) and not a.settled(0.0, 0.011)


def ok(v, sev=Severity.NO_ALARM, status=Status.NO_ALARM):
    return {"Y": Reading(v, sev, status=status)}


def test_nan_and_invalid_samples_are_discarded_and_retried():
    m = Scripted(
        [ok(math.nan), {"Y": Reading(5.0, Severity.INVALID)}, {"Y": Reading(1.0, connected=False)}, ok(2.0), ok(4.0)]
    )
    meas = m.measure_objective(EXPR, {"y": "Y"}, shots=2, retry_interval=0)
    assert meas.objective == 3.0 and meas.discarded == 3 and meas.shots == 2
    assert meas.severity["Y"] == Severity.INVALID and len(meas.flags) == 3


def test_too_many_unusable_samples_fault():
    m = Scripted([ok(math.nan)])
    with pytest.raises(MeasurementFault, match="4 unusable samples"):
        m.measure_objective(EXPR, {"y": "Y"}, shots=1, max_retries=3, retry_interval=0)


def test_major_faults_and_minor_is_flagged():
    with pytest.raises(AlarmFault, match=r"MAJOR alarm on Y \(HIHI\)"):  # the record's status, as a screen shows it
        Scripted([ok(1.0, Severity.MAJOR, Status.HIHI)]).measure_objective(EXPR, {"y": "Y"})
    meas = Scripted([ok(1.0, Severity.MINOR, Status.HIGH)]).measure_objective(EXPR, {"y": "Y"})
    assert meas.objective == 1.0 and meas.flags == ["MINOR alarm on Y (HIGH)"] and meas.severity["Y"] == 1
    assert Reading(1.0, Severity.MAJOR, status=99).status_name == "99"  # a code of a newer EPICS, kept


def test_objective_expression_of_a_non_finite_result_is_discarded():
    # y/y at y = 0 has no value: a sample that must not reach the GP
    m = Scripted([{"Y": Reading(0.0)}, {"Y": Reading(1.0)}])
    meas = m.measure_objective(Expression("y / y", ["y"]), {"y": "Y"}, retry_interval=0)
    assert meas.objective == 1.0 and meas.discarded == 1
