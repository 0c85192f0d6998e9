"""EpicsMachine against the simulated IOC over CA (the IOC of this folder's conftest)."""

import math
import threading
import time

import pytest

from service.machine import Severity, WriteRefused
from service.machine.epics import EpicsMachine
from service.problem import Variable
from tests.service.daemon.conftest import OPERATOR, QUADS


def in_thread(fn):
    """EpicsMachine belongs to the thread that made it, as in the daemon's run thread."""
    out = {}

    def body():
        try:
            out["value"] = fn()
        except BaseException as err:  # noqa: BLE001 - re-raised in the test's thread
            out["error"] = err

    t = threading.Thread(target=body)
    t.start()
    t.join(60)
    if "error" in out:
        raise out["error"]
    return out["value"]


@pytest.mark.parametrize("batch", [False, True])
def test_read_write_settle_and_a_refused_put(machine, batch):
    def body():
        m = EpicsMachine(batch=batch)
        r = m.read([*QUADS, "OTRS:IN20:571:XRMS", "NO:SUCH:PV"])
        assert {q: r[q].value for q in QUADS} == OPERATOR
        assert r["OTRS:IN20:571:XRMS"].usable and r["OTRS:IN20:571:XRMS"].severity == Severity.NO_ALARM
        assert not r["NO:SUCH:PV"].connected and not r["NO:SUCH:PV"].usable
        target = {QUADS[0]: -2.6, QUADS[1]: 2.5}
        m.write(target, "test")
        m.settle([Variable(name=q, low=-10, high=10, atol=0.01) for q in target], timeout=10)
        assert {q: m.read([q])[q].value for q in target} == target
        # QE01's DRVH is -1.081: the IOC refuses -1.0, pyepics says 1, the readback check catches it
        with pytest.raises(WriteRefused, match="QUAD:IN20:425:BCTRL: wrote -1 but it reads back -1.9"):
            m.write({QUADS[2]: -1.0}, "test")
        with pytest.raises(WriteRefused, match="not connected"):
            m.write({"NO:SUCH:PV": 1.0}, "test")
        return True

    assert in_thread(body)


def test_a_put_the_ioc_clamps_is_called_clamped(machine):
    machine.clamp()  # as EPICS base: a put beyond DRVH is clamped to it and still succeeds

    def body():
        m = EpicsMachine()
        with pytest.raises(WriteRefused, match=r"QUAD:IN20:425:BCTRL: wrote -1, clamped by the IOC at DRVH = -1.08"):
            m.write({QUADS[2]: -1.0}, "test")
        with pytest.raises(WriteRefused, match=r"QUAD:IN20:361:BCTRL: wrote -9, clamped by the IOC at DRVL = -4.3"):
            m.write({QUADS[0]: -9.0}, "test")
        return m.read([QUADS[2]])[QUADS[2]].value

    assert in_thread(body) == pytest.approx(-1.08076)


def test_a_disconnect_under_a_read_gives_a_disconnected_reading_not_an_exception(machine, ioc):
    def body():
        m = EpicsMachine(get_timeout=10.0)
        assert all(r.connected for r in m.read(QUADS).values())
        machine.hang(3.0)  # the IOC stops answering: the next read waits for its replies ...
        time.sleep(0.2)
        threading.Timer(1.0, ioc.process.kill).start()  # ... and the IOC dies under it
        return m.read(QUADS)

    try:
        readings = in_thread(body)
    finally:
        ioc.process.wait()
        ioc.start()
    assert all(not r.connected and not r.usable for r in readings.values()), readings


def test_use_from_another_thread_is_refused(machine):
    m = in_thread(EpicsMachine)
    with pytest.raises(RuntimeError, match="other than the one"):
        m.read(QUADS)
    assert not math.isnan(OPERATOR[QUADS[0]])
