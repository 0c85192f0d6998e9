"""The LCLS copper injector: its PV interface, a physics simulator, and the paper's tuning problems."""

from pathlib import Path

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

# The sim-to-machine mismatches of the paper's LCLS cases (models.mismatch YAML), for `heron sim-ioc --mismatch`
MISMATCHES = Path(__file__).parent / "mismatches"

__all__ = [
    "INJECTOR_INPUTS",
    "INJECTOR_OUTPUTS",
    "LCLS_OBJECTIVE",
    "LCLS_OBJECTIVE_ALIASES",
    "MISMATCHES",
    "NINE_D_RANGES",
    "SIMULATION_STUDY_RANGES",
    "THIRTEEN_D_RANGES",
    "Gun",
    "InjectorSimulator",
    "Lattice",
]
