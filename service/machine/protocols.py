"""PV names with a protocol: `ca://NAME` (or a bare name) over Channel Access, `pva://NAME` over PV
Access. One run may mix both; the machine for each protocol is made when a name first needs it, so a
site without p4p runs its CA-only configs as before."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import TypeVar

from service.machine.base import Machine, Reading
from service.naming import split_protocol

T = TypeVar("T")


class ProtocolMachine(Machine):
    """Routes each name to the machine of its protocol, under the bare PV name."""

    def __init__(self, factories: Mapping[str, Callable[[], Machine]]):
        self._factories = dict(factories)
        self._machines: dict[str, Machine] = {}

    def _machine(self, protocol: str) -> Machine:
        if protocol not in self._machines:
            self._machines[protocol] = self._factories[protocol]()
        return self._machines[protocol]

    def _each(self, names: Sequence[str], call: Callable[[Machine, list[str]], Mapping[str, T]]) -> dict[str, T]:
        groups: dict[str, dict[str, str]] = {}
        for name in names:
            protocol, pv = split_protocol(name)
            groups.setdefault(protocol, {})[pv] = name
        out: dict[str, T] = {}
        for protocol, named in groups.items():
            answers = call(self._machine(protocol), list(named))
            out.update({named[pv]: answer for pv, answer in answers.items()})
        return {name: out[name] for name in names}

    def read(self, names: Sequence[str]) -> dict[str, Reading]:
        """Each name read by its protocol's machine."""
        return self._each(names, lambda machine, pvs: machine.read(pvs))

    def write(self, setpoints: Mapping[str, float], reason: str) -> None:
        """One write per protocol, in the order they first appear; if one is refused, those before it stay written."""
        groups: dict[str, dict[str, float]] = {}
        for name, value in setpoints.items():
            protocol, pv = split_protocol(name)
            groups.setdefault(protocol, {})[pv] = value
        for protocol, values in groups.items():
            self._machine(protocol).write(values, reason)

    def drive_limits(self, names: Sequence[str]) -> dict[str, tuple[float, float] | None]:
        """Each name's drive limits from its protocol's machine."""
        return self._each(names, lambda machine, pvs: machine.drive_limits(pvs))

    def write_access(self, names: Sequence[str]) -> dict[str, bool]:
        """Each name's write access from its protocol's machine."""
        return self._each(names, lambda machine, pvs: machine.write_access(pvs))

    def close(self) -> None:
        """Close the machines made so far."""
        for machine in self._machines.values():
            machine.close()
