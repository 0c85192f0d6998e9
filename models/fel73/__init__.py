"""fel73: an LCLS-like hard-X-ray line with 73 tunable quadrupoles whose objective is the FEL pulse energy."""

from models.fel73.channels import FEL73_INPUTS, OUTPUT_NAMES, PULSE_ENERGY, RANGE_FRACTION
from models.fel73.simulator import Fel73Simulator

__all__ = ["FEL73_INPUTS", "OUTPUT_NAMES", "PULSE_ENERGY", "RANGE_FRACTION", "Fel73Simulator"]
