"""The simulator against the public lume-impact LCLS injector run, from the cathode to L0A's entrance.

That IMPACT-T run (lume-impact's templates/lcls_injector: 250 pC, a radial Gaussian of σ 0.4 mm cut at
1.5 σ, a 7.5 ps Tukey pulse, SOL1 at 0.243 T, the gun at 47.0 MV/m and 293.54°, 10 000 particles)
stops at 2 m; its fort.24 and fort.26 give the rms size, the normalized emittance and the bunch length
along z. Inside SOL1's field IMPACT-T's lab-frame emittance includes the field's canonical term, so it
is compared only outside it.
"""

from __future__ import annotations

import copy
import math
from dataclasses import replace
from typing import Any

import torch

from models.injector.simulator import (
    FWHM_TO_TUKEY,
    SOLENOID_T_PER_KGM,
    InjectorSimulator,
    _Tracker,
)

# z (m) → (x rms mm, εn x µm or None), read from the run's fort.24
IMPACT_T_ENVELOPE: dict[float, tuple[float, float | None]] = {
    0.084: (0.979, None),
    0.50: (1.40, 1.37),
    0.99: (0.675, 1.33),
    1.485: (0.255, 1.19),
}
IMPACT_T_SIGMA_Z_UM = 515.0  # fort.26 at 2 m
IMPACT_T_LASER_CUTOFF_SIGMAS = 1.5  # the run's distgen input


def envelope(sim: InjectorSimulator) -> dict[str, Any]:
    """The simulator's x rms (mm) and εn x (µm) at the run's z, and its bunch length (µm) at L0A's entrance,
    for the run's settings and laser (the simulator's own gun and cathode: see the simulator's docstring)."""
    sim = copy.copy(sim)
    sim.gun = replace(sim.gun, laser_cutoff_sigmas=IMPACT_T_LASER_CUTOFF_SIGMAS)
    x = sim.defaults()[None].clone()
    x[0, 0], x[0, 1] = 400.0, 7.5 / FWHM_TO_TUKEY
    x[0, 3] = 0.243 / SOLENOID_T_PER_KGM
    with torch.no_grad():
        tr = _Tracker(sim, x)
        sizes, emittances = {}, {}
        for z in IMPACT_T_ENVELOPE:
            if z < 0.1:
                tr._gun()
            else:
                if tr.z < 0.1:
                    tr._solenoid()
                tr._drift_to(z)
            w = tr._weights()
            projected = tr.beam.weighted_sum(w)
            sizes[z] = math.sqrt(float(projected.xx)) * 1e3
            emittances[z] = float(projected.emittances()[0]) * 1e6
        arrival = tr._arrival()
        mean = (w * arrival).sum(-1, keepdim=True)
        sigma_t = torch.sqrt((w * (arrival - mean) ** 2).sum() + (w * tr.bin**2).sum() / 12)
    out: dict[str, Any] = {"x_rms_mm": sizes, "emit_x_um": emittances}
    return {**out, "sigma_z_um": float(sigma_t) * 2.998e8 * 1e6}
