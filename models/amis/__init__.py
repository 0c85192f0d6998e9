"""An ATLAS/AMIS-like heavy-ion line: simulator and transmission surrogate.

Nothing about the real AMIS line is public beyond the paper's sketch (a quadrupole triplet and a
doublet tuned for transmission to a target), so this line is invented, with these parts:

    entrance collimator (r 8 mm) · FC1 · 0.6 m · Q1 F 0.25 m · Q2 D 0.40 m · Q3 F 0.25 m ·
    2.3 m · mid-line slit (r 12 mm) · 2.3 m · Q4 D 0.30 m · Q5 F 0.30 m · 2.5 m ·
    target collimator (r 5 mm) · target

- Quads have 25 mm bores, drifts 30 to 50 mm pipes; each quad's magnetic centre is off the line by
  a few tenths of a mm, so an off-axis beam is steered and the best tune is not the symmetric one.
- Currents (0 to 100 A) become gradients by a linear calibration, ``g = ±(0.05 T/m/A · I + 0.02 T/m)``
  (the offset is remanence), and strengths ``k = g / Bρ``.
- Tracking is linear transverse optics (thick quads, drifts) of a fixed, seeded Gaussian ensemble
  of macro-particles; a particle is lost where it leaves an aperture (ends of every element, middle
  of every quad). Transmission = particles on target / particles at FC1.
- Species: 14N⁵⁺ and 16O⁶⁺ at 1.5 MeV/u (Bρ 0.494 and 0.470 T·m), with different incoming Twiss
  parameters, emittances, centroids and currents (see ``species.py``).
- Left out: space charge, energy spread and chromaticity, fringe fields, higher-order optics,
  x-y coupling, scattering on aperture edges.

What the line does (4000 particles): quads off transmits < 1 %, all quads at 100 A nothing; the
best 14N tune (≈ 83, 71, 62, 46, 50 A) transmits ≈ 100 % of 14N but ≈ 33 % of 16O; over uniform
random settings, transmission of the two species correlates with Pearson r ≈ 0.86.
"""

from models.amis.simulator import AMIS_INPUTS, AMIS_OUTPUTS, LATTICE, AmisSimulator
from models.amis.species import SPECIES, Species

__all__ = ["AMIS_INPUTS", "AMIS_OUTPUTS", "LATTICE", "SPECIES", "AmisSimulator", "Species"]
