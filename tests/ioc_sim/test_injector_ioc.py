"""The injector IOC over Channel Access on loopback, driven with pyepics as a client would."""

from __future__ import annotations

import math
import time

import epics
import numpy as np
import pytest

from models.injector import INJECTOR_INPUTS, INJECTOR_OUTPUTS
from models.registry import machine
from service.machine.sim import input_pvs

INJECTOR = machine("injector")

# The timeout covers fixture setup too: the first test also waits for the package's IOCs to start
# (ServerProcess allows 120 s under load; 15 s measured at load average 12).
pytestmark = pytest.mark.timeout(150)

QE01 = "QUAD:IN20:425:BCTRL"
QE01_BACT = "QUAD:IN20:425:BACT"
QE01_TRIM = "QUAD:IN20:425:STATCTRLSUB.T"
QE02 = "QUAD:IN20:441:BCTRL"
XRMS, YRMS = "OTRS:IN20:571:XRMS", "OTRS:IN20:571:YRMS"
PVS = [input_pvs(c, INJECTOR.read_only_inputs) for c in INJECTOR_INPUTS]
WRITABLE = [p for p in PVS if p.writable]


def read(name: str) -> dict:
    """Value, severity and status of one fresh get."""
    md = epics.get_pv(name, form="time").get_with_metadata(use_monitor=False, timeout=2.0)
    assert md is not None, f"{name} did not answer"
    return md


def get(name: str) -> float:
    return read(name)["value"]


def wait_until(condition, timeout: float = 5.0, period: float = 0.02) -> float:
    start = time.monotonic()
    while not condition():
        if time.monotonic() - start > timeout:
            raise AssertionError(f"condition not met within {timeout} s")
        time.sleep(period)
    return time.monotonic() - start


def settled(names=(QE01,)) -> bool:
    trims = [input_pvs(next(c for c in INJECTOR_INPUTS if c.name == n)).trim for n in names]
    return all(get(t) == 0 for t in trims)


def test_every_input_and_output_is_served_with_the_models_limits(injector):
    fields = [".DRVL", ".DRVH", ".LOPR", ".HOPR", ".PREC", ""]
    names = [p.setpoint + f for p in PVS for f in fields] + [p.readback for p in PVS if p.readback]
    for name in names + [c.name for c in INJECTOR_OUTPUTS]:
        epics.get_pv(name, form="time")  # all searches go out together; the reads below wait for theirs
    for p in PVS:
        c = p.channel
        assert get(p.setpoint) == pytest.approx(c.default)
        if p.readback is None:  # laser and charge: measured, a single read-only PV
            assert not epics.get_pv(p.setpoint).write_access
            continue
        assert get(p.readback) == pytest.approx(c.default, abs=1e-3 * max(c.high - c.low, 1e-9))
        assert not epics.get_pv(p.readback).write_access
        assert epics.get_pv(p.setpoint).write_access == p.writable
        # Tools such as Badger take their bounds from .DRVL/.DRVH.
        assert (get(p.setpoint + ".DRVL"), get(p.setpoint + ".DRVH")) == pytest.approx((c.low, c.high))
        assert (get(p.setpoint + ".LOPR"), get(p.setpoint + ".HOPR")) == pytest.approx((c.low, c.high))
        assert get(p.setpoint + ".PREC") >= 2
    tunable = [c.name for c in INJECTOR_INPUTS if not c.fixed and c.name not in INJECTOR.read_only_inputs]
    assert [p.setpoint for p in WRITABLE] == tunable
    for c in INJECTOR_OUTPUTS:
        assert math.isfinite(get(c.name))
        assert not epics.get_pv(c.name).write_access


def test_readback_follows_setpoint_at_the_slew_rate_while_trim_status_is_set(injector):
    injector.set_slew(1.0)  # ranges per second
    c = next(c for c in INJECTOR_INPUTS if c.name == QE01)
    target = c.low + 0.1 * (c.high - c.low)
    expected_s = abs(target - c.default) / (c.high - c.low)  # 0.9 s at 1 range/s
    start = time.monotonic()
    assert epics.caput(QE01, target, wait=True) == 1
    assert get(QE01) == pytest.approx(target)
    assert get(QE01_TRIM) != 0  # set by the put itself, before the next scan
    injector.wait_updates(2)
    assert target < get(QE01_BACT) < c.default  # on its way
    wait_until(lambda: get(QE01_TRIM) == 0)
    took = time.monotonic() - start
    # Not before the slew allows (less one scan period); the upper margin is for a loaded CI box.
    assert expected_s - 0.15 < took < expected_s + 1.5
    span = c.high - c.low
    assert get(QE01_BACT) == pytest.approx(target, abs=6e-4 * span)  # 6σ of the readback noise


def test_outputs_are_the_model_at_the_readbacks(injector):
    injector.set_noise(output=0.0, readback=0.0)
    settings = {QE01: -3.0, QE02: 2.5, "ACCL:IN20:300:L0A_PDES": -5.0}
    for name, value in settings.items():
        epics.caput(name, value, wait=True)
    readback = {p.setpoint: p.readback for p in PVS if p.setpoint in settings}
    # every readback at its setpoint (the slewed phase included), then a fresh computation of the outputs
    wait_until(lambda: all(get(readback[n]) == pytest.approx(v, abs=1e-9) for n, v in settings.items()), 30.0)
    injector.wait_updates()
    # as the IOC computes it, with its float32 NN: a batch of one here may round differently from the IOC's
    want = INJECTOR.served_model().evaluate(settings)
    for c in INJECTOR_OUTPUTS:
        assert get(c.name) == pytest.approx(float(want[c.name]), rel=1e-6), c.name
    assert get(XRMS) != pytest.approx(float(INJECTOR.served_model().evaluate({})[XRMS]), rel=1e-3)


def test_output_noise_has_the_configured_relative_size(injector):
    injector.set_noise(output=0.05)
    samples = []
    for _ in range(20):
        injector.wait_updates(1)
        samples.append(get(XRMS))
    rel = np.std(samples, ddof=1) / np.mean(samples)
    # 20 samples estimate σ to ±16 % (1 σ); the band is ±3 of those.
    assert 0.05 * 0.52 < rel < 0.05 * 1.48


def test_out_of_limit_put_is_refused_and_leaves_the_value_unchanged(injector):
    before, readback = get(QE01), get(QE01_BACT)
    high = get(QE01 + ".DRVH")
    # pyepics reports success for a put the server refused (it returns 1): confirm with a readback.
    assert epics.caput(QE01, high + 1.0, wait=True) == 1
    assert get(QE01) == before
    assert get(QE01_TRIM) == 0
    injector.wait_updates()
    assert get(QE01_BACT) == pytest.approx(readback, abs=1e-2)
    # caproto marks the refused setpoint MAJOR/WRITE, on its own alarm only, until the next accepted put.
    md = read(QE01)
    assert (md["severity"], md["status"]) == (2, 2)
    assert read(QE02)["severity"] == 0
    assert epics.caput(QE01, -2.0, wait=True) == 1
    assert get(QE01) == -2.0
    assert read(QE01)["severity"] == 0


def test_narrowing_drvh_narrows_what_a_put_may_do(injector):
    screen = epics.PV(QE02 + ".DRVH", auto_monitor=True)  # as an operator screen follows it: by monitor
    assert screen.get(timeout=5) == 7.56
    epics.caput(QE02 + ".DRVH", 3.0, wait=True)
    assert get(QE02 + ".DRVH") == 3.0
    epics.caput(QE02, 4.0, wait=True)
    assert get(QE02) == pytest.approx(-0.1794)
    epics.caput(QE02, 2.9, wait=True)
    assert get(QE02) == 2.9
    assert wait_until(lambda: screen.get() == 3.0) < 5.0
    injector.reset()
    assert get(QE02 + ".DRVH") == 7.56
    assert wait_until(lambda: screen.get() == 7.56) < 5.0
    screen.disconnect()


def test_fixed_and_measured_inputs_refuse_puts(injector):
    for name, value in [("ACCL:IN20:300:L0A_ADES", 60.0), ("CAMR:IN20:186:R_DIST", 300.0), (QE01_BACT, -2.0)]:
        before = get(name)
        # No write access: unlike a refused value, pyepics raises for this one.
        with pytest.raises(epics.ca.CASeverityException, match="Write access denied"):
            epics.caput(name, value, wait=True)
        assert get(name) == before


def test_invalid_fault_marks_every_output_and_nothing_else(injector):
    injector.fault("invalid")
    for c in INJECTOR_OUTPUTS:
        md = read(c.name)
        assert (md["severity"], md["status"]) == (3, 9), c.name  # INVALID / COMM
        assert math.isfinite(md["value"])
    assert read(QE01_BACT)["severity"] == 0
    assert read(QE01)["severity"] == 0
    injector.fault("invalid", on=False)
    assert all(read(c.name)["severity"] == 0 for c in INJECTOR_OUTPUTS)


def test_nan_fault_gives_nan_readings_without_alarm(injector):
    injector.fault("nan")
    for c in INJECTOR_OUTPUTS:
        md = read(c.name)
        assert math.isnan(md["value"]) and md["severity"] == 0, c.name
    injector.reset()
    assert math.isfinite(get(XRMS))


def test_a_stuck_readback_stays_while_others_follow(injector):
    injector.stick(QE01)
    injector.wait_updates(1)
    frozen = get(QE01_BACT)
    epics.caput(QE01, -3.0, wait=True)
    epics.caput(QE02, 3.0, wait=True)
    wait_until(lambda: settled([QE02]))
    injector.wait_updates(3)
    assert get(QE01_BACT) == frozen
    assert get(QE01_TRIM) != 0  # the trim never completes
    assert get("QUAD:IN20:441:BACT") == pytest.approx(3.0, abs=1e-2)
    injector.stick("")  # freed: it moves on
    wait_until(lambda: settled([QE01]))
    assert get(QE01_BACT) == pytest.approx(-3.0, abs=1e-2)


def test_hang_the_ioc_stops_answering_and_comes_back(injector):
    injector.hang(2.0)
    time.sleep(0.3)
    start = time.monotonic()
    assert epics.get_pv(XRMS).get(use_monitor=False, timeout=0.5) is None
    assert time.monotonic() - start >= 0.45
    wait_until(lambda: epics.get_pv(XRMS).get(use_monitor=False, timeout=0.5) is not None, timeout=10)
    before = injector.updates()
    injector.wait_updates(2)
    assert injector.updates() >= before + 2
    assert get("SIM:INJECTOR:FAULT:HANG") == 0.0


def test_reset_restores_defaults_and_clears_faults(injector):
    epics.caput(QE01, -5.0, wait=True)
    injector.fault("invalid")
    injector.set_noise(output=0.2)
    drifted = get("SIM:INJECTOR:DRIFT:ELAPSED")
    injector.reset()
    assert get("SIM:INJECTOR:DRIFT:ELAPSED") < min(drifted, 1.0)  # the drift clock restarts
    default = next(c.default for c in INJECTOR_INPUTS if c.name == QE01)
    assert default == -1.08076  # on its range's upper edge: inside the IOC's own DRVH
    assert get(QE01) == pytest.approx(default) and get(QE01 + ".DRVH") == pytest.approx(default)
    assert get(QE01_BACT) == pytest.approx(default, abs=1e-2)
    assert read(XRMS)["severity"] == 0
    assert get("SIM:INJECTOR:NOISE:OUTPUT") == 0.01
    assert get("SIM:INJECTOR:FAULT:INVALID") == 0


def test_bad_simulator_settings_are_refused(injector):
    epics.caput("SIM:INJECTOR:NOISE:OUTPUT", -1.0, wait=True)
    assert get("SIM:INJECTOR:NOISE:OUTPUT") == 0.01
    with pytest.raises(RuntimeError, match="refused"):
        injector.stick("QUAD:IN20:999:BCTRL")
