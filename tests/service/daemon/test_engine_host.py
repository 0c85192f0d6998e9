"""The engine in its worker process: the same suggestions as in-process, errors passed back, and a
suggest() under way stopped within a second of ABORT, whether it cooperates or is stuck in one call."""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest
import torch

from service.cancel import Cancelled
from service.config import RunConfig
from service.daemon import wiring
from service.daemon.engine_host import EngineHost
from service.engine import EngineSettings
from tests.service.machine.toy import Bowl

CONFIG = RunConfig.model_validate({
    "variables": [
        {"name": "A:BCTRL", "low": -2.0, "high": 2.0, "max_travel": 1.5},
        {"name": "B:BCTRL", "low": -2.0, "high": 2.0, "max_travel": 1.5},
    ],
    "objective": {"pvs": {"y": "Y"}, "expression": "y", "direction": "minimize"},
    "prior": {"model": None, "weight": {"kind": "fixed", "w": 1.0}},
})
DATA = [({"A:BCTRL": -1.5, "B:BCTRL": -1.0}, 10.3), ({"A:BCTRL": 0.5, "B:BCTRL": 1.5}, 0.6),
        ({"A:BCTRL": -0.5, "B:BCTRL": 0.2}, 3.0)]


class SlowBowl(Bowl):
    """Bowl that takes `seconds` per evaluation of `at_least` points or more (the acquisition's and
    the prior search's batches; not the few points of a prediction). Pickled by reference: the
    worker imports this module."""

    def __init__(self, seconds: float, at_least: int = 1):
        super().__init__()
        self.seconds, self.at_least = seconds, at_least

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[:-1].numel() >= self.at_least:
            time.sleep(self.seconds)
        return super().forward(x)


@pytest.fixture(scope="module")
def host():
    host = EngineHost(call_timeout=60.0, cancel_grace=0.5)
    host.start()
    yield host
    host.close()


MEASURING_S = 3.0  # a warm fit on these 100 points: 0.02 s on the 2-core box at load 4 (a cold one 0.2 s)


def _abort_after(seconds: float) -> threading.Event:
    abort = threading.Event()
    threading.Timer(seconds, abort.set).start()
    return abort


def test_remote_engine_suggests_what_the_in_process_engine_does(host):
    local, remote = wiring.engine_of(CONFIG, Bowl(), DATA), host.engine_of(CONFIG, Bowl(), DATA)
    assert remote.suggest() == local.suggest()
    x = {"A:BCTRL": 0.9, "B:BCTRL": 1.1}
    local.observe(x, 0.02)
    remote.observe(x, 0.02)
    assert remote.suggest() == local.suggest()
    # fitted_on too: the worker may have fitted ahead before the state call came (see the next test)
    timings = {k: getattr(remote.state, k) for k in ("fit_s", "acq_s", "fitted_on")}
    assert remote.state == local.state.model_copy(update=timings)
    assert remote.prior_prediction(x) == pytest.approx(local.prior_prediction(x))
    with pytest.raises(ValueError, match="A:BCTRL"):  # the worker's exception, raised here
        remote.prior_prediction({"A:BCTRL": 9.0, "B:BCTRL": 0.0})


def test_the_worker_fits_ahead_while_the_machine_measures_and_suggests_the_same(host):
    lag_from = EngineSettings().lagged_fit_with_prior_from  # the prior carries weight: the fit lags from here
    assert lag_from is not None
    grid = torch.linspace(-1.9, 1.9, 4).tolist()
    many = [({"A:BCTRL": a, "B:BCTRL": b}, (a - 1) ** 2 + (b - 1) ** 2) for a in grid for b in grid][: lag_from - 1]
    local, remote = wiring.engine_of(CONFIG, Bowl(), many), host.engine_of(CONFIG, Bowl(), many)
    for n, x_next in ((lag_from - 1, {"A:BCTRL": 0.9, "B:BCTRL": 1.1}), (lag_from, {"A:BCTRL": 1.05, "B:BCTRL": 0.95})):
        assert remote.suggest() == local.suggest()
        time.sleep(MEASURING_S)  # the machine at work: the worker fits on all n meanwhile
        assert remote.state.fitted_on == n
        assert local.state.fitted_on == (n if n < lag_from else n - 1)  # in-process, lagged: not yet
        for engine in (local, remote):
            engine.observe(x_next, 0.01)
    assert remote.suggest() == local.suggest()  # which fitted inline what the worker fitted ahead


def test_abort_stops_a_cooperating_suggest_and_keeps_the_worker(host):
    engine = host.engine_of(CONFIG, SlowBowl(0.05), DATA)  # 50 ms per prior call: seconds per suggest
    worker = host._worker
    t0 = time.monotonic()
    with pytest.raises(Cancelled):
        engine.suggest(cancelled=_abort_after(0.5).is_set)
    assert time.monotonic() - t0 < 0.5 + 0.5
    assert host._worker is worker and worker.alive  # stopped at the next evaluation: nothing killed
    engine.observe({"A:BCTRL": 1.0, "B:BCTRL": 1.0}, 0.0)  # and the engine goes on


def test_abort_kills_a_worker_stuck_in_one_call_and_a_fresh_one_takes_over(host):
    engine = host.engine_of(CONFIG, SlowBowl(30.0, at_least=100), DATA)  # one call of 30 s: no check in between
    stuck = host._worker
    t0 = time.monotonic()
    with pytest.raises(Cancelled, match="worker was stopped"):
        engine.suggest(cancelled=_abort_after(0.3).is_set)
    assert time.monotonic() - t0 < 0.3 + 0.5 + 0.5  # grace, then the kill
    assert not stuck.alive
    with pytest.raises(RuntimeError, match="rebuild the engine"):
        engine.suggest()
    rebuilt = host.engine_of(CONFIG, Bowl(), DATA)  # from the stored evaluations, as RESUME does
    assert set(rebuilt.suggest()) == {"A:BCTRL", "B:BCTRL"}
    assert host._worker is not stuck


def test_runaway_computation_is_stopped_at_the_call_timeout():
    host = EngineHost(call_timeout=10.0)  # every call's limit: the build too, on a box that may be busy
    try:
        engine = host.engine_of(CONFIG, Bowl(), DATA)
        engine.set_prior(wiring.objective_prior(CONFIG, SlowBowl(60.0, at_least=100)))  # a prior sent over
        t0 = time.monotonic()
        with pytest.raises(RuntimeError, match="longer than 10 s"):
            engine.suggest()
        assert time.monotonic() - t0 < 10.0 + 2.0
    finally:
        host.close()


def test_the_run_config_can_turn_the_prior_optimum_starts_off():
    raw = CONFIG.model_dump()
    raw["prior"]["optimum_starts"] = False
    on, off = wiring.engine_of(CONFIG, Bowl()), wiring.engine_of(RunConfig.model_validate(raw), Bowl())
    # without data the suggestion is the prior's own optimum (1, 1) with the starts, a Sobol point without
    assert on.suggest() == pytest.approx({"A:BCTRL": 1.0, "B:BCTRL": 1.0}, abs=1e-3)
    x = off.suggest()
    assert abs(x["A:BCTRL"] - 1.0) + abs(x["B:BCTRL"] - 1.0) > 0.05


def test_the_daemons_side_of_the_engine_boundary_imports_no_torch():
    code = ("import sys, service.daemon.engine_host, service.engine.state; "
            "sys.exit(sorted(m for m in ('torch', 'botorch', 'gpytorch') if m in sys.modules) or 0)")
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).returncode == 0
