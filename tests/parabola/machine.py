"""The parabola's registry entry, found through HERON_MACHINES=tests.parabola.machine."""

from models.registry import MachineEntry

MACHINE = MachineEntry(
    name="parabola",
    simulator="tests.parabola.simulator:Parabola",
    surrogate="parabola",
    trainer="tests.parabola.simulator:train",
)
