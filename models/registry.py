"""The simulated machines Heron knows, in one place.

Each entry names, by dotted path (so that nothing heavy is imported until it is used), the machine's
simulator, its shipped surrogate, its trainer and what its simulated IOC needs to know. The CLI
(`heron sim-ioc --machine`, `heron train`), the daemon's `sim:NAME` machines and priors, and the IOC
all read this registry.

Adding a machine: a folder under models/ with its simulator (a MachineModel) and trainer, and one
entry below. A machine that lives outside this package (a lab's own, a test's) is a module with a
`MACHINE = MachineEntry(...)` attribute, named in the environment variable HERON_MACHINES
(comma-separated module paths), which every Heron process reads.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import structlog

from models.errors import ModelError

if TYPE_CHECKING:  # torch comes with the models: `heron --help` stays fast
    from models.base import MachineModel

log = structlog.get_logger(__name__)

PLUGINS_ENV = "HERON_MACHINES"


def _resolve(path: str) -> Callable[..., Any]:
    module, _, attr = path.partition(":")
    return getattr(importlib.import_module(module), attr)


@dataclass(frozen=True)
class MachineEntry:
    name: str
    simulator: str  # "module:callable" returning the simulator (a MachineModel); takes species= if any
    surrogate: str | None = None  # shipped model name; "{species}" is filled in, e.g. "amis_{species}"
    trainer: str | None = None  # "module:callable(out: Path, seed: int, quick: bool, progress: bool) -> str"
    read_only_inputs: frozenset[str] = frozenset()  # measured on the machine, never set by a tuner
    beam_loss_outputs: frozenset[str] = frozenset()  # intensity-like outputs that collapse when the beam is lost
    species: tuple[str, ...] = ()  # what the machine can be switched between; the first is the default
    complete: str | None = None  # "module:callable(model, species) -> model": outputs a surrogate lacks
    serve_simulator: bool = False  # the IOC serves the simulator, shipped surrogate or not (it is fast and the truth)

    def check_species(self, species: str | None) -> str | None:
        """The species to use (the default if None); ValueError for one this machine does not have."""
        if species is None:
            return self.species[0] if self.species else None
        if species not in self.species:
            raise ValueError(f"species {species!r}: {self.name} has species {list(self.species) or 'none'}")
        return species

    def simulate(self, species: str | None = None) -> MachineModel:
        """The machine's own simulator."""
        species = self.check_species(species)
        factory = _resolve(self.simulator)
        return factory(species=species) if self.species else factory()

    def surrogate_name(self, species: str | None = None) -> str | None:
        if self.surrogate is None:
            return None
        return self.surrogate.format(species=self.check_species(species))

    def served_model(
        self, path: str | Path | None = None, trust: bool = False, species: str | None = None
    ) -> MachineModel:
        """What the simulated IOC serves: the model file at `path`, else the shipped surrogate (unless
        `serve_simulator`), else the simulator."""
        from models.io import load_model, load_shipped, shipped_path

        species = self.check_species(species)
        name = self.surrogate_name(species)
        if path is not None:
            model, source = load_model(path, trust=trust), str(path)
        elif self.serve_simulator:
            log.info("model", machine=self.name, species=species, source="simulator")
            return self.simulate(species)
        elif name is not None and shipped_path(name).exists():
            model, source = load_shipped(name), f"shipped:{name}"
        else:
            log.info("model", machine=self.name, species=species, source="simulator", reason=f"{name} not shipped")
            return self.simulate(species)
        log.info("model", machine=self.name, species=species, source=source)
        return _resolve(self.complete)(model, species) if self.complete else model

    def train(self, out: Path, seed: int = 0, quick: bool = False, progress: bool = True) -> str:
        """Train the machine's shipped surrogates into `out`; returns a markdown summary."""
        if self.trainer is None:
            raise ValueError(f"machine {self.name} has no trainer")
        return _resolve(self.trainer)(out, seed=seed, quick=quick, progress=progress)


_BUILT_IN = (
    MachineEntry(
        name="injector",
        simulator="models.injector:InjectorSimulator",
        surrogate="injector",
        trainer="models.injector.training:train",
        read_only_inputs=frozenset({"CAMR:IN20:186:R_DIST", "Pulse_length", "FBCK:BCI0:1:CHRG_S"}),
    ),
    MachineEntry(
        name="amis",
        simulator="models.amis:AmisSimulator",
        surrogate="amis_{species}",
        trainer="models.amis.training:train",
        beam_loss_outputs=frozenset({"AMIS:TGT:CURRENT", "transmission"}),
        species=("14N", "16O"),
        complete="models.amis.beam_currents:with_beam_currents",
    ),
    MachineEntry(
        name="fel73",
        simulator="models.fel73:Fel73Simulator",
        surrogate="fel73",
        trainer="models.fel73.training:train",
        beam_loss_outputs=frozenset({"GDET:FEE1:241:ENRC", "transmission"}),
        serve_simulator=True,  # ~1 ms a setting: the IOC serves the tracking itself; the NN is a prior
    ),
)


class PluginError(ModelError, RuntimeError):
    """A module named in $HERON_MACHINES that cannot be used; the message is one line naming it."""


def machines() -> dict[str, MachineEntry]:
    """Every machine: the built-in ones and those of the modules named in $HERON_MACHINES.

    A plugin adds machines; one whose name is taken (a built-in's, another plugin's) is refused, not
    put in its place. Raises PluginError.
    """
    entries = {e.name: e for e in _BUILT_IN}
    for module in filter(None, (m.strip() for m in os.environ.get(PLUGINS_ENV, "").split(","))):
        try:
            entry = getattr(importlib.import_module(module), "MACHINE", None)
        except Exception as err:  # noqa: BLE001 - a plugin may raise anything on import: name it in one line
            raise PluginError(f"{PLUGINS_ENV}: cannot import {module}: {type(err).__name__}: {err}") from None
        if not isinstance(entry, MachineEntry):
            raise PluginError(f"{PLUGINS_ENV}: module {module} has no MACHINE = MachineEntry(...)")
        if entry.name in entries:
            raise PluginError(f"{PLUGINS_ENV}: module {module} names machine {entry.name!r}, which is taken; "
                              "rename it")
        entries[entry.name] = entry
    return entries


def machine(name: str) -> MachineEntry:
    known = machines()
    if name not in known:
        raise KeyError(f"unknown machine {name!r}; known: {', '.join(sorted(known))}")
    return known[name]


def simulator_of(spec: str) -> MachineModel:
    """`sim:NAME[:SPECIES]` → that machine's simulator (the daemon's sim: machines and priors)."""
    kind, _, rest = spec.partition(":")
    name, _, species = rest.partition(":")
    if kind != "sim" or not name:
        raise ValueError(f"{spec!r}: use sim:NAME[:SPECIES], NAME one of {', '.join(sorted(machines()))}")
    return machine(name).simulate(species or None)
