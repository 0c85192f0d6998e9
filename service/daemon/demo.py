"""The end-to-end demo over Channel Access: simulated IOC + daemon as subprocesses, a 9-D run via PVs.

Everything runs on free loopback ports with its own CA environment, and is shut down at the end
(or on Ctrl-C, after an ABORT that restores the machine).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import yaml

from service.ca_server import free_port, loopback_env
from service.site_files import example_config

PREFIX = "DEMO:"
CONFIG = "injector_9d"
# The "machine" differs from what the prior learned, as the real injector differs from simulation.
MISMATCH = {
    "input_offset": {"SOLN:IN20:121:BCTRL": 0.0001, "QUAD:IN20:525:BCTRL": 0.05},
    "output_scale": {"OTRS:IN20:571:XRMS": 1.05, "OTRS:IN20:571:YRMS": 0.97},
}


def _prior_model() -> tuple[str | None, str]:
    from models.io import shipped_path

    if shipped_path("injector").exists():
        return "injector", "NN prior: the shipped injector surrogate (models/shipped/injector)"
    # The simulator itself would be a prior too, but at ~1 s per evaluation far too slow for the
    # acquisition optimizer; the constant prior keeps the demo short.
    return None, "constant prior (no injector surrogate shipped; `heron train injector` makes one)"


class _Process:
    def __init__(self, name: str, argv: list[str], env: dict[str, str], log: Path):
        self.name, self.log = name, log
        with open(log, "wb") as out:
            self.p = subprocess.Popen(argv, env=env, stdout=out, stderr=subprocess.STDOUT)

    def wait_for(self, pv: str, timeout: float) -> None:
        import epics

        channel = epics.get_pv(pv)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.p.poll() is not None:
                break
            if channel.wait_for_connection(timeout=0.5) and channel.get(use_monitor=False, timeout=1.0) is not None:
                return
        raise RuntimeError(f"{self.name} did not come up; its log {self.log} ends:\n{self.log.read_text()[-2000:]}")

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(30)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait()


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # SIGTERM too: shut the children down on the way out


def run_demo(steps: int, keep: bool) -> int:
    """Run the demo: the IOC and the daemon as subprocesses, one run of `steps` steps started and followed over CA.

    The exit status: 0 when the run is done (its best point printed, its plot written), 1 if it was refused or
    ended otherwise, 130 on Ctrl-C or SIGTERM (after an ABORT). `keep`: keep the IOC's and the daemon's logs."""
    signal.signal(signal.SIGTERM, _interrupt)
    ioc_port, daemon_port = free_port(), free_port()
    os.environ.update(loopback_env([ioc_port, daemon_port]))  # before pyepics' first CA call
    from service.machine.epics import start_repeater

    start_repeater()  # else libca's first context looks for a caRepeater executable, which pyepics does not ship
    import epics
    from tqdm import tqdm

    from service.store import RunStore
    from service.store.plot import plot_run

    work = Path(tempfile.mkdtemp(prefix="heron-demo-"))
    configs = work / "configs"
    configs.mkdir()
    cfg = yaml.safe_load(example_config(CONFIG).read_text())  # shipped in the package, as the models are
    prior, prior_text = _prior_model()
    cfg.update(steps=steps, end_action="set_best")
    cfg["prior"]["model"] = prior
    cfg["objective"]["shots"] = 1
    (configs / f"{CONFIG}.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    (work / "mismatch.yaml").write_text(yaml.safe_dump(MISMATCH))
    store_path = work / "runs.sqlite"

    print(f"Heron demo: simulated LCLS injector IOC on 127.0.0.1:{ioc_port}, daemon on 127.0.0.1:{daemon_port}")
    print(f"  prior: {prior_text}; the IOC's machine is mismatched (see {work / 'mismatch.yaml'})")
    env = {**os.environ, **loopback_env([ioc_port, daemon_port])}
    procs: list[_Process] = []
    try:
        ioc = _Process("simulated IOC", [sys.executable, "-m", "ioc_sim", "--machine", "injector", "--slew", "2.0",
                                         "--mismatch", str(work / "mismatch.yaml")],
                       {**env, "EPICS_CA_SERVER_PORT": str(ioc_port)}, work / "ioc.log")
        procs.append(ioc)
        daemon = _Process("daemon", [sys.executable, "-m", "service.cli", "--log-json", "serve", "--prefix", PREFIX,
                                     "--configs", str(configs), "--store", str(store_path)],
                          {**env, "EPICS_CA_SERVER_PORT": str(daemon_port)}, work / "daemon.log")
        procs.append(daemon)
        ioc.wait_for("SIM:INJECTOR:TICK", 90)
        daemon.wait_for(PREFIX + "HEARTBEAT", 90)
        print("  both up; starting the run through Channel Access:")
        print(f"    caproto-put -S {PREFIX}CONFIG {CONFIG}; caproto-put {PREFIX}CMD START")
        seq = epics.caget(PREFIX + "CMD_SEQ", use_monitor=False)
        epics.caput(PREFIX + "CONFIG", CONFIG, wait=True)
        epics.caput(PREFIX + "CMD", "START", wait=True)
        if epics.caget(PREFIX + "CMD_SEQ", use_monitor=False) != seq + 1:  # a refused put still returns 1
            print("START refused:", epics.caget(PREFIX + "MSG.VAL$", as_string=True, count=256, use_monitor=False))
            return 1
        state = _follow(epics, tqdm, steps)
        msg = epics.caget(PREFIX + "MSG.VAL$", as_string=True, count=256, use_monitor=False)
        if state != "DONE":
            print(f"the run ended in {state}: {msg}\n  daemon log: {work / 'daemon.log'}")
            return 1
        store = RunStore(store_path)
        run = store.run()
        evals = store.evaluations(run.id)
        first = evals[0].objective
        measured = [e for e in evals if e.observed and e.objective is not None]
        best = min(measured, key=lambda e: e.objective or 0.0)
        names = epics.caget(PREFIX + "VAR_NAMES", use_monitor=False)
        values = epics.caget(PREFIX + "VAR_BEST", use_monitor=False)
        print(f"\n{msg}")
        print(f"objective f = sqrt(sx²+sy²) + |sx−sy| (µm): first point {first:.1f}, best {run.best_objective:.1f}"
              f" at evaluation {best.idx} of {len(evals)}")
        for n, v in zip(names, values):
            print(f"  {n:<22} {v: .5f}")
        plot = plot_run(run, evals, work / f"{run.id}.png", events=store.events(run.id))
        print(f"plot: {plot}   (heron runs --store {store_path} plot {run.id})")
        store.close()
        return 0
    except KeyboardInterrupt:
        print("\ninterrupted: aborting the run (the daemon restores the machine)")
        epics.caput(PREFIX + "CMD", "ABORT", wait=True, timeout=2)
        return 130
    finally:
        for p in reversed(procs):
            p.stop()
        if not keep:
            for f in ("ioc.log", "daemon.log"):
                (work / f).unlink(missing_ok=True)
        print(f"shut down; files in {work}")


def _follow(epics: ModuleType, tqdm: Callable[..., Any], steps: int) -> str:
    """A progress bar over STEP until the run ends; returns the final STATE."""
    get = lambda name, **kw: epics.caget(PREFIX + name, use_monitor=False, **kw)  # noqa: E731
    bar = tqdm(total=steps, desc="tuning", unit="step", leave=True)
    shown = None
    try:
        while True:
            state = get("STATE", as_string=True)
            step = int(get("STEP") or 0)
            now = (state, step, get("OBJ_BEST"), get("PRIOR_W"))
            if now != shown:
                bar.n = step
                bar.set_postfix(state=state, best=f"{now[2]:.1f} µm", prior_w=f"{now[3]:.2f}", refresh=False)
                bar.refresh()
                shown = now
            if state in ("DONE", "FAULT", "IDLE"):  # IDLE after START: refused or aborted
                return state
            time.sleep(0.25)
    finally:
        bar.close()

