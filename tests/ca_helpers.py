"""Start a Channel Access server (the simulated IOC, the daemon) as a subprocess in tests.

Use the ports of ``tests/conftest.py`` (``ca_ports``), so that pyepics in the test process finds it::

    from ca_helpers import ServerProcess, sim_ioc_argv

    @pytest.fixture(scope="package")   # package, not session: another folder may serve on the same port
    def injector_ioc(ca_ports):
        with ServerProcess(sim_ioc_argv("injector"), ca_ports.server_env(ca_ports.ioc),
                           ready_pv="SIM:INJECTOR:TICK") as ioc:
            yield ioc

Package scope needs an ``__init__.py`` in the test folder. Two servers on one port hide each other,
so a fixture must stop its server before another folder's fixture starts one on the same port.

Between tests, reset the simulator (``ioc_sim.control.SimControl(...).reset()``) instead of
restarting it. ``restart()`` is for tests of a server that goes away and comes back.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import epics


def sim_ioc_argv(machine: str, *args: str) -> list[str]:
    """The command line of ``heron sim-ioc --machine MACHINE ARGS`` in this interpreter."""
    return [sys.executable, "-m", "ioc_sim", "--machine", machine, *args]


def wait_for_pv(name: str, timeout: float = 30.0, process: subprocess.Popen | None = None) -> bool:
    """Poll until ``name`` answers a get (True), ``timeout`` passes or ``process`` exits (False)."""
    pv = epics.get_pv(name)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process is not None and process.poll() is not None:
            return False
        if pv.wait_for_connection(timeout=0.5) and pv.get(use_monitor=False, timeout=1.0) is not None:
            return True
    return False


class ServerProcess:
    """A server subprocess; ready once ``ready_pv`` answers. Its output goes to ``log_path``."""

    def __init__(self, argv: Sequence[str], env: Mapping[str, str], ready_pv: str, log_path: Path | None = None):
        self.argv, self.env, self.ready_pv = list(argv), dict(env), ready_pv
        self.log_path = log_path or Path(tempfile.mkstemp(prefix="heron-server-", suffix=".log")[1])
        self.process: subprocess.Popen | None = None

    def start(self, timeout: float = 60.0) -> ServerProcess:
        return self.launch().wait_ready(timeout)

    def launch(self) -> ServerProcess:
        """Start the process without waiting: launch several, then ``wait_ready`` each, to start them together."""
        with open(self.log_path, "ab") as log:
            self.process = subprocess.Popen(self.argv, env=self.env, stdout=log, stderr=subprocess.STDOUT)
        return self

    def wait_ready(self, timeout: float = 60.0) -> ServerProcess:
        if not wait_for_pv(self.ready_pv, timeout, self.process):
            code = self.process.poll()
            self.stop()
            why = (
                f"exited with code {code}" if code is not None else f"did not serve {self.ready_pv} within {timeout} s"
            )
            raise RuntimeError(f"{self.argv} {why}:\n{self.log_tail()}")
        return self

    def stop(self, timeout: float = 5.0, sig: int = signal.SIGTERM) -> None:
        """``sig`` (a clean shutdown for Heron's servers), then SIGKILL after ``timeout``.

        SIGTERM by default: a test run from a non-interactive shell's background job inherits SIGINT
        as ignored, and so do its children, unless the server restores the handler."""
        if self.process is None or self.process.poll() is not None:
            return
        self.process.send_signal(sig)
        try:
            self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()

    def restart(self, timeout: float = 60.0) -> ServerProcess:
        self.stop()
        return self.start(timeout)

    @property
    def alive(self) -> bool:
        return self.process is not None and self.process.poll() is None

    def log_tail(self, n: int = 4000) -> str:
        return self.log_path.read_text(errors="replace")[-n:]

    def __enter__(self) -> ServerProcess:
        return self.start()

    def __exit__(self, exc_type, *exc) -> None:
        self.stop()
        if exc_type is None:
            os.unlink(self.log_path)
