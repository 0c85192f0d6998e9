"""SASE FEL performance from beam parameters: Ming Xie's 3D gain-length fit, saturation power and length.

M. Xie, "Design optimization for an X-ray free electron laser driven by SLAC linac", PAC 1995, and
"Exact and variational solutions of 3D eigenmodes in high gain FELs", NIM A 445 (2000) 59:

* Pierce parameter ρ = [ (I/I_A) K² [JJ]² / (16 γ³ σ² k_u²) ]^(1/3), planar undulator (K peak),
  [JJ] = J₀(ξ) − J₁(ξ), ξ = K² / (4 + 2K²); resonance λ = λ_u (1 + K²/2) / 2γ².
* 1D gain length L_1D = λ_u / (4π√3 ρ); the three scaled parameters η_d = L_1D λ / (4π σ²)
  (diffraction), η_ε = (L_1D / β)(4π ε / λ) (emittance), η_γ = 4π (L_1D / λ_u) σ_η (energy spread);
  L_g = L_1D (1 + Λ(η_d, η_ε, η_γ)) with Xie's 19-coefficient fit.
* P_sat = 1.6 ρ (L_1D / L_g)² P_beam, P_beam = E I / e; shot-noise power P_n = ρ² c E / λ;
  L_sat = L_g ln(P_sat / (α P_n)), α = 1/9.

The power along the undulator is the logistic solution of dP/dz = P (1 − P/P_sat) / L_g that starts
from the effective noise power α P_n: P(z) = P_sat / (1 + (P_sat / α P_n − 1) e^(−z/L_g)). It grows
exponentially, P ≈ α P_n e^(z/L_g), well before saturation, reaches P_sat/2 at L_sat and P_sat well
after, smoothly (differentiably) in between; a beam with P_sat below α P_n does not amplify at all.
Post-saturation growth (tapering, the slow rise past L_sat) is left out. Pulse energy = the power at
the end of the undulator × the duration Q / I of the lasing bunch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from scipy.special import jv

from models.fel73.lattice import C_LIGHT, MC2_EV

ALFVEN_A = 17_045.0
E_CHARGE = 1.602176634e-19
NOISE_ALPHA = 1 / 9
XIE = (0.45, 0.57, 0.55, 1.6, 3.0, 2.0, 0.35, 2.9, 2.4, 51.0, 0.95, 3.0, 5.4, 0.7, 1.9, 1140.0, 2.2, 2.9, 3.2)


@dataclass(frozen=True)
class Undulator:
    period: float  # m
    k: float  # peak K, planar
    length: float  # m of magnetic length

    @property
    def jj(self) -> float:
        xi = self.k**2 / (4 + 2 * self.k**2)
        return float(jv(0, xi) - jv(1, xi))

    def wavelength(self, gamma: torch.Tensor | float) -> torch.Tensor | float:
        return self.period * (1 + self.k**2 / 2) / (2 * gamma**2)


def xie_lambda(eta_d: torch.Tensor, eta_e: torch.Tensor, eta_g: torch.Tensor) -> torch.Tensor:
    """Λ of Xie's fit; L_g = L_1D (1 + Λ). The η are positive."""
    a = XIE
    return (a[0] * eta_d ** a[1] + a[2] * eta_e ** a[3] + a[4] * eta_g ** a[5]
            + a[6] * eta_e ** a[7] * eta_g ** a[8] + a[9] * eta_d ** a[10] * eta_g ** a[11]
            + a[12] * eta_d ** a[13] * eta_e ** a[14] + a[15] * eta_d ** a[16] * eta_e ** a[17] * eta_g ** a[18])


def ming_xie(undulator: Undulator, energy_ev: float, current: torch.Tensor, sigma: torch.Tensor,
             emittance: torch.Tensor, beta: torch.Tensor, energy_spread: float) -> dict[str, torch.Tensor]:
    """Gain length, saturation power and length of a round beam of rms size ``sigma`` (m).

    ``emittance`` is geometric (m·rad), ``beta`` the mean β in the undulator (m), ``energy_spread``
    the relative rms slice energy spread, ``current`` the peak current (A).
    """
    gamma = energy_ev / MC2_EV
    k_u = 2 * math.pi / undulator.period
    wavelength = undulator.wavelength(gamma)
    rho = ((current / ALFVEN_A) * (undulator.k * undulator.jj) ** 2
           / (16 * gamma**3 * sigma**2 * k_u**2)) ** (1 / 3)
    l1d = undulator.period / (4 * math.pi * math.sqrt(3) * rho)
    eta_d = l1d * wavelength / (4 * math.pi * sigma**2)
    eta_e = (l1d / beta) * 4 * math.pi * emittance / wavelength
    eta_g = 4 * math.pi * (l1d / undulator.period) * energy_spread
    gain_length = l1d * (1 + xie_lambda(eta_d, eta_e, eta_g))
    beam_power = energy_ev * current  # W: eV per electron × electrons per second × e
    saturation_power = 1.6 * rho * (l1d / gain_length) ** 2 * beam_power
    noise_power = rho**2 * C_LIGHT * energy_ev * E_CHARGE / wavelength
    # ln(P_sat / α P_n) < 0 where the beam cannot amplify: no saturation length then (0)
    saturation_length = gain_length * torch.log(saturation_power / (NOISE_ALPHA * noise_power)).clamp_min(0.0)
    return {"rho": rho, "l1d": l1d, "eta_d": eta_d, "eta_e": eta_e, "eta_g": eta_g, "gain_length": gain_length,
            "saturation_power": saturation_power, "saturation_length": saturation_length,
            "noise_power": noise_power, "wavelength": torch.as_tensor(wavelength)}


def power_at(z: float, gain_length: torch.Tensor, saturation_power: torch.Tensor,
             noise_power: torch.Tensor) -> torch.Tensor:
    """FEL power (W) after ``z`` metres of undulator: logistic growth from α P_n to P_sat."""
    ratio = saturation_power / (NOISE_ALPHA * noise_power)
    u = z / gain_length
    # 1 + (ratio − 1) e^(−u) as a sum of two non-negative terms: no cancellation where ratio → 0
    return saturation_power / (-torch.expm1(-u) + ratio * torch.exp(-u))
