"""The LCLS copper injector: its PV interface, a physics simulator, and the paper's tuning problems."""

from models.injector.channels import (
    INJECTOR_INPUTS,
    INJECTOR_OUTPUTS,
    LCLS_OBJECTIVE,
    LCLS_OBJECTIVE_ALIASES,
    NINE_D_RANGES,
    SIMULATION_STUDY_RANGES,
    THIRTEEN_D_RANGES,
)
from models.injector.simulator import Gun, InjectorSimulator, Lattice

__all__ = [
    "INJECTOR_INPUTS",
    "INJECTOR_OUTPUTS",
    "LCLS_OBJECTIVE",
    "LCLS_OBJECTIVE_ALIASES",
    "NINE_D_RANGES",
    "SIMULATION_STUDY_RANGES",
    "THIRTEEN_D_RANGES",
    "Gun",
    "InjectorSimulator",
    "Lattice",
]
