"""The LCLS photo-injector gun: a 1.6-cell S-band π-mode standing wave, phased and scaled like the model's.

The on-axis accelerating field is ℰ(z, t) = E0 e(z) sin(ωt + φ): a cathode cell of 0.6 × λ/2 whose
field peaks on the cathode and falls to zero at its iris, then a full cell of λ/2 with the opposite
sign. An electron gains dγ/dz = eℰ/mc²; to first order in its distance r from the axis the paraxial
fields Er = (r/2)∂ℰ/∂z and Bθ = −(r/2c²)∂ℰ/∂t push it by

    d(βγ r')/dz = −(e / 2mc²β) (∂ℰ/∂z + (β/c) ∂ℰ/∂t) r,

the gun's RF focusing and defocusing (the exit kick among it), which differ from slice to slice by
their RF phase: the gun's RF emittance. As in the IMPACT-T model of the injector, the gun is phased for the
highest energy of a single electron and scaled so that it leaves at 6 MeV total energy.
"""

from __future__ import annotations

import math

import torch

MC2_EV = 0.51099895e6
C_LIGHT = 299_792_458.0
RF_FREQUENCY = 2.856e9
OMEGA = 2 * math.pi * RF_FREQUENCY
WAVELENGTH = C_LIGHT / RF_FREQUENCY
CATHODE_CELL = 0.6 * WAVELENGTH / 2
GUN_LENGTH = CATHODE_CELL + WAVELENGTH / 2
START = 1e-5  # m: the first 10 µm are crossed at the emission field (uniform acceleration from rest)


def profile(z: float) -> tuple[float, float]:
    """e(z) and de/dz of the two cells; zero outside the gun."""
    if z < 0 or z > GUN_LENGTH:
        return 0.0, 0.0
    if z <= CATHODE_CELL:
        u = math.pi * z / (2 * CATHODE_CELL)
        return math.cos(u), -math.pi / (2 * CATHODE_CELL) * math.sin(u)
    u = 2 * math.pi * (z - CATHODE_CELL) / WAVELENGTH
    return -math.sin(u), -2 * math.pi / WAVELENGTH * math.cos(u)


def grid(steps: int) -> list[float]:
    """z from START to the gun exit, spaced quadratically: the electrons start at rest."""
    return [START + (GUN_LENGTH - START) * (i / steps) ** 2 for i in range(steps + 1)]


def start(e0: float, phase: torch.Tensor, mte_ev: float) -> tuple[torch.Tensor, torch.Tensor]:
    """γ and time (s, after emission) at z = START, crossed at the emission field from the MTE's kinetic energy."""
    field = e0 * torch.sin(phase)  # V/m; positive accelerates
    if bool((field <= 0).any()):
        raise ValueError("a slice leaves the cathode at a decelerating phase of the gun")
    accel = field / MC2_EV * C_LIGHT**2  # m/s² (non-relativistic: eℰ/m)
    v0 = C_LIGHT * math.sqrt(2 * mte_ev / MC2_EV)
    dt = (torch.sqrt(v0**2 + 2 * accel * START) - v0) / accel
    gamma = 1.0 + mte_ev / MC2_EV + field * START / MC2_EV
    return gamma, dt


def derivatives(z: float, gamma: torch.Tensor, t: torch.Tensor, e0: float, phase: torch.Tensor,
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """dγ/dz and dt/dz of an electron at z, launched at ``phase`` (t counted from its emission)."""
    e, _ = profile(z)
    dgamma = e0 / MC2_EV * e * torch.sin(OMEGA * t + phase)
    beta = _beta(gamma)
    return dgamma, 1 / (beta * C_LIGHT)


def _beta(gamma: torch.Tensor) -> torch.Tensor:
    # an electron sent back to the cathode (only at launch phases far from the operating one) stalls there
    return torch.sqrt(1 - torch.clamp(gamma, min=1 + 1e-9) ** -2)


def rk4(z0: float, z1: float, gamma: torch.Tensor, t: torch.Tensor, e0: float, phase: torch.Tensor,
        ) -> tuple[torch.Tensor, torch.Tensor]:
    h = z1 - z0
    k1g, k1t = derivatives(z0, gamma, t, e0, phase)
    k2g, k2t = derivatives(z0 + h / 2, gamma + h / 2 * k1g, t + h / 2 * k1t, e0, phase)
    k3g, k3t = derivatives(z0 + h / 2, gamma + h / 2 * k2g, t + h / 2 * k2t, e0, phase)
    k4g, k4t = derivatives(z1, gamma + h * k3g, t + h * k3t, e0, phase)
    return gamma + h / 6 * (k1g + 2 * k2g + 2 * k3g + k4g), t + h / 6 * (k1t + 2 * k2t + 2 * k3t + k4t)


def rf_focusing(z: float, gamma: torch.Tensor, t: torch.Tensor, e0: float, phase: torch.Tensor) -> torch.Tensor:
    """κ in d(βγ r')/dz = −κ r: the paraxial RF force of the gun per unit offset (1/m)."""
    e, de = profile(z)
    beta = _beta(gamma)
    rf = OMEGA * t + phase
    d_dz = e0 * de * torch.sin(rf)
    d_dt = e0 * e * OMEGA * torch.cos(rf)
    return (d_dz + beta / C_LIGHT * d_dt) / (2 * MC2_EV * beta)


def exit_energy(e0: float, phase: torch.Tensor, mte_ev: float, steps: int) -> torch.Tensor:
    """Total energy (eV) at the gun exit of electrons launched at ``phase`` (rad), no space charge."""
    z = grid(steps)
    gamma, t = start(e0, phase, mte_ev)
    for i in range(steps):
        gamma, t = rk4(z[i], z[i + 1], gamma, t, e0, phase)
    return gamma * MC2_EV


def phase_and_scale(total_energy_ev: float, mte_ev: float, steps: int) -> tuple[float, float]:
    """The peak field E0 (V/m) and the launch phase (rad) of the highest exit energy, that energy being
    ``total_energy_ev``: the gun phased and scaled on a single electron, as in the IMPACT-T model."""
    e0 = 100e6
    coarse = torch.linspace(math.radians(1.0), math.radians(179.0), 357, dtype=torch.float64)
    for _ in range(5):
        energy = torch.nan_to_num(exit_energy(e0, coarse, mte_ev, steps), nan=0.0)
        best = float(coarse[int(energy.argmax())])
        fine = torch.linspace(best - 0.01, best + 0.01, 201, dtype=torch.float64)
        fine_energy = exit_energy(e0, fine, mte_ev, steps)
        phase, peak = float(fine[int(fine_energy.argmax())]), float(fine_energy.max())
        # the kinetic energy gained scales close to linearly with the field
        e0 *= (total_energy_ev - MC2_EV) / (peak - MC2_EV)
    return e0, phase
