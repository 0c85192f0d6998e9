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
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import caproto as ca
import epics


def sim_ioc_argv(machine: str, *args: str) -> list[str]:
    """The command line of ``heron sim-ioc --machine MACHINE ARGS`` in this interpreter."""
    return [sys.executable, "-m", "ioc_sim", "--machine", machine, *args]


def serve_argv(prefix: str, configs: Path, store: Path, *args: str) -> list[str]:
    """The command line of ``heron --log-json serve`` with its PV prefix, configs folder and store, in this
    interpreter."""
    return [sys.executable, "-m", "service.cli", "--log-json", "serve", "--prefix", prefix,
            "--configs", str(configs), "--store", str(store), *args]


def wait_for_pv(name: str, timeout: float = 30.0, process: subprocess.Popen | None = None) -> bool:
    """Poll until ``name`` answers a get (True), ``timeout`` passes or ``process`` exits (False)."""
    pv = epics.get_pv(name)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process is not None and process.poll() is not None:
            return False
        try:
            if pv.wait_for_connection(timeout=0.5) and pv.get(use_monitor=False, timeout=1.0) is not None:
                return True
        except epics.ca.ChannelAccessGetFailure:  # a circuit to a server just killed, not yet noticed as gone
            continue
    return False


class ServerProcess:
    """A server subprocess; ready once ``ready_pv`` answers. Its output goes to ``log_path``."""

    def __init__(self, argv: Sequence[str], env: Mapping[str, str], ready_pv: str, log_path: Path | None = None):
        self.argv, self.env, self.ready_pv = list(argv), dict(env), ready_pv
        self.log_path = log_path or Path(tempfile.mkstemp(prefix="heron-server-", suffix=".log")[1])
        self.process: subprocess.Popen | None = None

    # 120 s: a server answers in seconds on an idle box, but the suite must pass beside two busy processes
    # on the 2 cores, where torch's import alone (in the IOC, the engine's worker) has taken over 30 s.
    def start(self, timeout: float = 120.0) -> ServerProcess:
        return self.launch().wait_ready(timeout)

    def launch(self) -> ServerProcess:
        """Start the process without waiting: launch several, then ``wait_ready`` each, to start them together."""
        with open(self.log_path, "ab") as log:
            self.process = subprocess.Popen(self.argv, env=self.env, stdout=log, stderr=subprocess.STDOUT)
        return self

    def wait_ready(self, timeout: float = 120.0) -> ServerProcess:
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


class NamedClient:
    """One CA circuit to a server on loopback whose client asserts the host and user names given.

    CA servers believe these names (nothing authenticates them), so a test can be any client. Unlike
    caproto's threading client, a put returns the server's reply, an ErrorResponse included::

        with NamedClient(port, host="opi1", user="alice") as client:
            assert client.access("HT:CMD") == AccessRights.READ | AccessRights.WRITE
            assert isinstance(client.put("HT:CONFIG", "small"), ca.WriteNotifyResponse)
    """

    def __init__(self, port: int, host: str, user: str, timeout: float = 5.0):
        self.sock = socket.create_connection(("127.0.0.1", port), timeout)
        self.circuit = ca.VirtualCircuit(our_role=ca.CLIENT, address=("127.0.0.1", port), priority=0)
        self.circuit.our_address = self.sock.getsockname()
        self.channels: dict[str, ca.ClientChannel] = {}
        self._send(ca.VersionRequest(priority=0, version=ca.DEFAULT_PROTOCOL_VERSION),
                   ca.HostNameRequest(host), ca.ClientNameRequest(user))

    def _send(self, *commands: ca.Message) -> None:
        self.sock.sendall(b"".join(self.circuit.send(*commands)))

    def _until(self, done) -> ca.Message:
        while True:
            data = self.sock.recv(65536)
            if not data:
                raise ConnectionError("the server closed the circuit")
            commands, _ = self.circuit.recv(data)
            for command in commands:
                self.circuit.process_command(command)
                if done(command):
                    return command

    def channel(self, name: str) -> ca.ClientChannel:
        if name not in self.channels:
            chan = ca.ClientChannel(name, self.circuit)
            self._send(chan.create())
            self._until(lambda c: isinstance(c, (ca.CreateChanResponse, ca.CreateChFailResponse)))
            if chan.states[ca.CLIENT] is not ca.CONNECTED:
                raise LookupError(f"{name}: the server has no such PV")
            self.channels[name] = chan
        return self.channels[name]

    def access(self, name: str) -> ca.AccessRights:
        return self.channel(name).access_rights

    def put(self, name: str, value: str | float) -> ca.Message:
        """Write with notification; the server's WriteNotifyResponse (its status says whether the put was
        taken) or ErrorResponse."""
        chan = self.channel(name)
        if isinstance(value, str):
            request = chan.write([value.encode()], data_type=ca.ChannelType.STRING, data_count=1, notify=True)
        else:
            request = chan.write([value], notify=True)
        self._send(request)
        return self._until(lambda c: isinstance(c, ca.ErrorResponse)
                           or (isinstance(c, ca.WriteNotifyResponse) and c.ioid == request.ioid))

    def refused(self, name: str, value: str | float) -> bool:
        """Whether the server refused this put (with notification)."""
        reply = self.put(name, value)
        return isinstance(reply, ca.ErrorResponse) or not reply.status.success

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> NamedClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
