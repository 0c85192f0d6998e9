"""The machines the IOC can simulate, and which model backs each by default.

The default is the shipped surrogate (``models/shipped/<name>``); until it is shipped, the project's
own simulator of the same machine stands in, and the log says which one is served.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from service.logs import get_logger

if TYPE_CHECKING:  # torch is imported only once a model is loaded: `heron --help` stays fast
    from models.base import MachineModel

log = get_logger(__name__)


@dataclass(frozen=True)
class MachineSpec:
    name: str
    read_only_inputs: frozenset[str]  # measured on the machine, never set by a tuner
    beam_loss_outputs: frozenset[str]  # intensity-like outputs that collapse when the beam is lost
    species: tuple[str, ...] = ()  # ion species the machine can be switched between; first is the default


def _injector_simulator(species: str | None) -> MachineModel:
    from models.injector import InjectorSimulator

    return InjectorSimulator()


def _amis_simulator(species: str | None) -> MachineModel:
    from models.amis import AmisSimulator

    return AmisSimulator(species=species or "14N")


INJECTOR = MachineSpec(
    name="injector",
    read_only_inputs=frozenset({"CAMR:IN20:186:R_DIST", "Pulse_length", "FBCK:BCI0:1:CHRG_S"}),
    beam_loss_outputs=frozenset(),
)
AMIS = MachineSpec(
    name="amis",
    read_only_inputs=frozenset(),
    beam_loss_outputs=frozenset({"AMIS:TGT:CURRENT", "transmission"}),
    species=("14N", "16O"),
)
MACHINES = {m.name: m for m in (INJECTOR, AMIS)}
_SIMULATORS: dict[str, Callable[[str | None], MachineModel]] = {"injector": _injector_simulator, "amis": _amis_simulator}


def _complete(machine: MachineSpec, model: MachineModel, species: str | None) -> MachineModel:
    if machine.name == "amis" and model.output_names == ["transmission"]:
        from ioc_sim.beam_currents import WithBeamCurrents
        from models.amis import AmisSimulator

        return WithBeamCurrents(model, AmisSimulator(species=species or "14N").fc1_current)
    return model


def shipped_name(machine: MachineSpec, species: str | None = None) -> str:
    return f"{machine.name}_{species}" if species else machine.name


def load_default(machine: MachineSpec, species: str | None = None) -> MachineModel:
    """The shipped surrogate of ``machine`` (and ``species``), else its simulator."""
    from models.io import load_shipped, shipped_path

    name = shipped_name(machine, species)
    if shipped_path(name).exists():
        log.info("model", machine=machine.name, species=species, source=f"shipped:{name}")
        return _complete(machine, load_shipped(name), species)
    log.info("model", machine=machine.name, species=species, source="simulator", reason=f"{name} not shipped yet")
    return _SIMULATORS[machine.name](species)


def load_path(machine: MachineSpec, path: str | Path, trust: bool, species: str | None = None) -> MachineModel:
    """Any lume-torch model YAML of ``machine`` (Heron's own, or another lab's with ``trust``)."""
    from models.io import load_model

    log.info("model", machine=machine.name, species=species, source=str(path), trust=trust)
    return _complete(machine, load_model(path, trust=trust), species)
