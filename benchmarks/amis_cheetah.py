"""Could AMIS track on Cheetah? The same particles, lattice and apertures on both, timed per batch.

models.amis.beamline composes each setting's affine maps first and moves only the two rows a check
needs; Cheetah moves every particle's 7 coordinates through every element, with an Aperture element
(elliptical, survival probabilities) wherever Heron checks one: after every element and at every
quad's middle. Both run on one thread, in float64.

    python -m benchmarks.amis_cheetah [--batches 1 64 256 1024]

Writes results.json into --out (default ./heron-results/amis-cheetah) and prints the table.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path
from typing import Any

import cheetah
import torch

from benchmarks.output import default
from models.amis.beamline import Aperture, Drift, track
from models.amis.simulator import LATTICE, AmisSimulator
from models.amis.species import ATOMIC_MASS_MEV

F64: dict[str, Any] = {"dtype": torch.float64}


def _aperture(radius: float) -> cheetah.Aperture:
    r = torch.tensor(radius, **F64)
    return cheetah.Aperture(x_max=r, y_max=r, shape="elliptical", **F64)


def cheetah_line(currents: torch.Tensor, rigidity: float) -> cheetah.Segment:
    """The AMIS line after its entrance collimator, vectorised over the settings ``currents`` [B, 5]."""
    elements, quad = [], 0
    for element in LATTICE[1:]:
        if isinstance(element, Aperture):
            elements.append(_aperture(element.radius))
        elif isinstance(element, Drift):
            elements += [cheetah.Drift(length=torch.tensor(element.length, **F64), **F64), _aperture(element.radius)]
        else:
            k1 = element.gradient(currents[:, quad]) / rigidity
            quad += 1
            for _ in range(2):  # halves: Heron checks the aperture at the middle too
                elements += [cheetah.Quadrupole(length=torch.tensor(element.length / 2, **F64), k1=k1,
                                                misalignment=torch.tensor(element.offset, **F64), **F64),
                             _aperture(element.radius)]
    return cheetah.Segment(elements)


def compare(batches: list[int], seed: int = 0) -> list[dict]:
    sim = AmisSimulator("14N", 4000, seed=seed)
    species = sim.species
    mass_ev = species.mass_number * ATOMIC_MASS_MEV * 1e6
    particle = cheetah.Species("14N", num_elementary_charges=torch.tensor(float(species.charge_state), **F64),
                               mass_eV=torch.tensor(mass_ev, **F64))
    energy = torch.tensor(mass_ev + species.energy_per_nucleon * species.mass_number * 1e6, **F64)
    coordinates = torch.zeros(len(sim.particles), 7, **F64)
    coordinates[:, :4], coordinates[:, 6] = sim.particles, 1.0
    rows = []
    for batch in batches:
        currents = 100 * torch.rand(batch, 5, generator=torch.Generator().manual_seed(batch), **F64)
        clock = time.process_time()
        alive = track(sim.particles, species.rigidity, currents, LATTICE[1:])
        heron_s = time.process_time() - clock
        line = cheetah_line(currents, species.rigidity)
        beam = cheetah.ParticleBeam(particles=coordinates, energy=energy, species=particle, **F64)
        clock = time.process_time()
        with torch.no_grad():
            survived = line.track(beam).survival_probabilities > 0.5
        cheetah_s = time.process_time() - clock
        difference = (alive.double().mean(-1) - survived.double().mean(-1)).abs().max()
        rows.append({"batch": batch, "particles": len(sim.particles), "heron_cpu_s": heron_s,
                     "cheetah_cpu_s": cheetah_s, "particles_disagreeing": int((alive != survived).sum()),
                     "max_transmission_difference": float(difference)})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64, 256, 1024])
    parser.add_argument("--out", type=Path, default=default("amis-cheetah"), help="results folder")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    rows = compare(args.batches)
    print("| settings | particles | Heron (s CPU) | Cheetah (s CPU) | Cheetah / Heron | particles that differ |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['batch']} | {r['particles']} | {r['heron_cpu_s']:.3f} | {r['cheetah_cpu_s']:.3f} | "
              f"{r['cheetah_cpu_s'] / max(r['heron_cpu_s'], 1e-9):.1f} | {r['particles_disagreeing']} |")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({"rows": rows, "load_average": os.getloadavg()[0]}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
