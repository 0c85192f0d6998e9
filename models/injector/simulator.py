"""A multi-slice envelope simulator of the LCLS copper injector, from the gun exit to the OTR2 screen.

Physics included
----------------
* The bunch is cut into longitudinal slices (a flat-top laser pulse of 1.65 × the FWHM PV, with
  Gaussian rise and fall). Each slice carries its own 4D transverse sigma matrix (x, x', y, y'), its
  own current and energy; the screen sees the charge-weighted sum of the slices. So the projected
  emittance and its *emittance compensation* by the solenoid come out of the slice dynamics (slices
  of different current rotate differently in phase space), not from a fitted formula.
* Cathode: rms spot size from ``R_DIST``; thermal emittance from the spot size and a mean transverse
  energy of 0.4 eV. Gun: 6 MeV at its exit, with the RF defocusing kick of the exit iris, whose
  strength depends on the slice's RF phase (this is the gun's RF emittance).
* Linear space charge of every slice (uniform elliptical slice of a long beam, any tilt), applied as
  kicks along all drifts, the solenoid and the cavities, with the slice's current and energy.
* SOL1 as a thick solenoid (kG·m → T: 0.51427; the hard-edge equivalent of a bell-shaped field,
  same ∫B dz and ∫B² dz, from the gun exit), with CQ01 and the π/4-tilted SQ01 (0.21 m integrated
  strength, kG → T/m: −0.47619) spread over it: their 0.36 m centre lies inside SOL1's field. The
  skew quad couples x and y, and so does the normal one through the
  solenoid's rotation; the coupling shows in the projected emittances.
* L0A and L0B as 3 m π-mode standing-wave cavities (Rosenzweig–Serafini): energy gain V·cos φ per
  slice, edge focusing, ponderomotive focusing and adiabatic damping. Slices at different RF phases
  gain different energies and see different focusing (RF-phase dependent emittance growth and
  energy spread), and velocity bunching in L0A changes the bunch length slightly.
* Thick quadrupoles QA01, QA02, QE01–QE04 (0.108 m, kG → T/m: −0.92593) seen at each slice's own
  energy (chromatic focusing; the sign is that of the electron's charge), drifts to OTR2 at
  14.236 m. XRMS/YRMS add a 30 µm rms screen resolution in quadrature, as a measured size would.

Calibrated on the reference's sanity ranges, with the gun's unlisted parameters (effective exit
field, laser rise time) chosen so that the emittance is 0.57 µm at the defaults, with its
compensation minimum at the default solenoid: defaults give σx ≈ 610 µm, σy ≈ 470 µm (the
reference: 300 and 125 µm), uniform random inputs 85–95 % of sizes in 0.05–5 mm, and the best of
the 9-variable problem f ≈ 0.044 mm with both sizes ≈ 31 µm.

Left out
--------
Non-linear space charge and the emittance growth it causes, wakefields, CSR, image charges on the
cathode, space-charge debunching, the gun's own phase and field (fixed), fringe-field shapes,
apertures and particle loss (the 16 mm quad bores), misalignments and dispersion, the Schottky
effect, and the slices' own longitudinal dynamics beyond velocity bunching in L0A. The result is an
envelope model: it reproduces the trends of the machine and lands near the reference's ranges; it
is not IMPACT-T.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from models.base import MachineModel
from models.injector import optics
from models.injector.channels import INJECTOR_INPUTS, INJECTOR_OUTPUTS

MC2_EV = 0.51099895e6
C_LIGHT = 299_792_458.0
ALFVEN_A = 17_045.0
RF_K = 2 * math.pi * 2.856e9 / C_LIGHT  # S-band wave number, 1/m

# PV unit → simulation unit (reference table)
SOLENOID_T_PER_KGM = 0.51427
CORRECTOR_T_PER_M_PER_KG = -0.47619
MAIN_QUAD_T_PER_M_PER_KG = -0.92593
FWHM_TO_FLAT_TOP = 1.65


@dataclass(frozen=True)
class Lattice:
    """Positions (m from the cathode) and lengths of the hard-edge elements."""

    gun_exit: float = 0.10
    # SOL1's field as the hard-edge solenoid with the same ∫B dz and ∫B² dz as a bell-shaped field of
    # 0.194 m effective length (∫B dz per peak field): √2 longer, √2 weaker. It starts at the gun exit.
    solenoid_center: float = 0.10 + 0.5 * math.sqrt(2) * 0.1 / SOLENOID_T_PER_KGM
    solenoid_length: float = math.sqrt(2) * 0.1 / SOLENOID_T_PER_KGM
    corrector_length: float = 0.21
    l0a_start: float = 1.485
    l0b_start: float = 5.329
    cavity_length: float = 3.0
    main_quads: tuple[float, ...] = (4.753, 5.081, 8.398, 8.793, 11.478, 11.871)
    quad_length: float = 0.108
    otr2: float = 14.236


@dataclass(frozen=True)
class Gun:
    """The parts of the photo-injector that are not among the 16 inputs."""

    kinetic_mev: float = 6.0
    mte_ev: float = 0.4
    # Net RF defocusing at the exit iris, κ = e E sin φ / (2 γ mc²). E is the effective field left
    # after the first cell's focusing; near φ = 90° its slice-to-slice variation (the gun's RF
    # emittance) is second order in the slice phase, as in Kim's analysis.
    exit_field_mv_per_m: float = 55.0
    exit_phase_deg: float = 90.0
    rise_time_ps: float = 0.1  # rms of the laser's rise and fall


class InjectorSimulator(MachineModel):
    """The LCLS injector in PV units: ``[..., 16]`` inputs → ``[..., 5]`` (XRMS, YRMS µm, σz m, εn m·rad)."""

    def __init__(
        self,
        lattice: Lattice = Lattice(),
        gun: Gun = Gun(),
        n_slices: int = 21,
        sc_step_m: float = 0.1,
        cavity_steps: int = 10,
        solenoid_steps: int = 6,
        screen_resolution_um: float = 30.0,
    ):
        super().__init__(INJECTOR_INPUTS, INJECTOR_OUTPUTS)
        self.lattice, self.gun = lattice, gun
        self.n_slices, self.sc_step_m = n_slices, sc_step_m
        self.cavity_steps, self.solenoid_steps = cavity_steps, solenoid_steps
        self.screen_resolution_um = screen_resolution_um

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=torch.float64)
        if x.shape[-1] != len(self.inputs):
            raise ValueError(f"expected [..., {len(self.inputs)}] inputs, got shape {tuple(x.shape)}")
        batch = x.shape[:-1]
        y = _Tracker(self, x.reshape(-1, x.shape[-1])).run()
        return y.reshape(*batch, len(self.outputs))


class _Tracker:
    """One pass of a batch of settings through the beamline; slices live in the last batch dim."""

    def __init__(self, sim: InjectorSimulator, x: torch.Tensor):
        self.lat, self.gun, self.sim = sim.lattice, sim.gun, sim
        self.x = x
        self._init_bunch()

    # --- the bunch at the gun exit ---------------------------------------------------------------

    def _init_bunch(self) -> None:
        x, gun, n = self.x, self.gun, self.sim.n_slices
        spot = x[:, 0:1] * 1e-6
        flat_top = x[:, 1:2] * 1e-12 * FWHM_TO_FLAT_TOP
        charge = x[:, 2:3] * 1e-9
        rise = gun.rise_time_ps * 1e-12
        # slice times across the pulse, head (t > 0) first
        half_span = flat_top / 2 + 2 * rise
        t = (
            torch.linspace(-1.0, 1.0, n, dtype=torch.float64) if n > 1 else torch.zeros(1, dtype=torch.float64)
        ) * half_span
        root2 = math.sqrt(2.0) * rise
        profile = 0.5 * (torch.erf((t + flat_top / 2) / root2) - torch.erf((t - flat_top / 2) / root2))
        self.weight = profile / profile.sum(-1, keepdim=True)
        self.current = charge / flat_top * profile  # A
        self.z = C_LIGHT * t  # m, head positive
        self.slice_width = 2 * C_LIGHT * half_span / max(n - 1, 1)
        self.gamma = torch.full_like(t, 1.0 + gun.kinetic_mev * 1e6 / MC2_EV)

        divergence = math.sqrt(gun.mte_ev / MC2_EV) / self._beta_gamma()
        sigma = torch.zeros(*t.shape, 4, 4, dtype=torch.float64)
        sigma[..., 0, 0] = sigma[..., 2, 2] = spot**2
        sigma[..., 1, 1] = sigma[..., 3, 3] = divergence**2
        # exit iris: x' += κ x, κ = e E sin(φ_exit + k z) / (2 γ mc²), defocusing
        phase = math.radians(gun.exit_phase_deg) + RF_K * self.z
        kappa = gun.exit_field_mv_per_m * 1e6 * torch.sin(phase) / (2 * self.gamma * MC2_EV)
        self.sigma = optics.transport(sigma, optics.thin_kick(self.gamma, -kappa, torch.zeros_like(kappa), -kappa))
        self.position = self.lat.gun_exit

    def _beta_gamma(self) -> torch.Tensor:
        return torch.sqrt(self.gamma**2 - 1.0)

    def _brho(self) -> torch.Tensor:
        return self._beta_gamma() * MC2_EV / C_LIGHT  # T·m

    # --- elements --------------------------------------------------------------------------------

    def _space_charge(self, ds: float) -> None:
        perveance = 2 * self.current / (ALFVEN_A * self._beta_gamma() ** 3)
        self.sigma = optics.transport(self.sigma, optics.space_charge_kick(self.sigma, perveance, ds))

    def _drift_to(self, end: float) -> None:
        """Drift with space charge, split-step: half drift, kick, half drift."""
        length = end - self.position
        if length < -1e-12:
            raise ValueError(f"element at {end} m overlaps the previous one ending at {self.position} m")
        # space charge weakens as 1/γ³: longer steps once the beam is accelerated
        step = self.sim.sc_step_m * float(self.gamma.detach().min()) / (1.0 + self.gun.kinetic_mev * 1e6 / MC2_EV)
        steps = max(1, math.ceil(length / step))
        half = optics.drift(length / steps / 2, self.gamma)
        for _ in range(steps):
            self.sigma = optics.transport(self.sigma, half)
            self._space_charge(length / steps)
            self.sigma = optics.transport(self.sigma, half)
        self.position = end

    def _solenoid_with_correctors(self) -> None:
        lat, n = self.lat, self.sim.solenoid_steps
        self._drift_to(lat.solenoid_center - lat.solenoid_length / 2)
        brho = self._brho()
        k_sol = self.x[:, 3:4] * SOLENOID_T_PER_KGM / math.sqrt(2) / (2 * brho)
        # CQ01/SQ01 integrated strengths, spread over the solenoid they sit in
        kl_normal = self.x[:, 4:5] * CORRECTOR_T_PER_M_PER_KG * lat.corrector_length / brho / n
        kl_skew = self.x[:, 5:6] * CORRECTOR_T_PER_M_PER_KG * lat.corrector_length / brho / n
        ds = lat.solenoid_length / n
        half = optics.solenoid(k_sol, ds / 2)
        kick = optics.thin_kick(self.gamma, kl_normal, kl_skew, -kl_normal)
        for _ in range(n):
            self.sigma = optics.transport(self.sigma, half)
            self.sigma = optics.transport(self.sigma, kick)
            self._space_charge(ds)
            self.sigma = optics.transport(self.sigma, half)
        self.position = lat.solenoid_center + lat.solenoid_length / 2

    def _cavity(self, start: float, amplitude: torch.Tensor, phase_deg: torch.Tensor) -> None:
        self._drift_to(start)
        length, n = self.lat.cavity_length, self.sim.cavity_steps
        phase = torch.deg2rad(phase_deg) - RF_K * self.z  # the head arrives earlier
        cos_phi = torch.cos(phase)
        gain = amplitude * 1e6 / MC2_EV * cos_phi
        gamma_prime = gain / length
        gamma_in = self.gamma
        self.sigma = optics.transport(self.sigma, optics.cavity_edge(gamma_prime, self.gamma, entrance=True))
        ds = length / n
        for i in range(1, n + 1):
            gamma_next = gamma_in + gain * i / n
            body = optics.cavity_body(self.gamma, gamma_next, gamma_prime, cos_phi)
            self.sigma = optics.transport(self.sigma, body)
            self.gamma = gamma_next
            self._space_charge(ds)
        self.sigma = optics.transport(self.sigma, optics.cavity_edge(gamma_prime, self.gamma, entrance=False))
        # R–S damp x' by γi/γf (β = 1); the exact factor is (βγ)i/(βγ)f, so εn stays conserved
        beta_ratio = torch.sqrt(1 - gamma_in**-2) / torch.sqrt(1 - self.gamma**-2)
        one = torch.ones_like(beta_ratio)
        self.sigma = optics.transport(self.sigma, torch.diag_embed(torch.stack([one, beta_ratio, one, beta_ratio], -1)))
        # velocity bunching: a slice lags light by ∫ ds / 2γ², less when it gains more energy
        lag = (1 / gamma_in - 1 / self.gamma) / (2 * gamma_prime)
        self.z = self.z - (lag - (self.weight * lag).sum(-1, keepdim=True))
        self.position = start + length

    def _quad(self, center: float, pv_kg: torch.Tensor) -> None:
        self._drift_to(center - self.lat.quad_length / 2)
        # k1 = q G / p with the electron's charge: a positive gradient defocuses electrons in x
        k1 = -pv_kg * MAIN_QUAD_T_PER_M_PER_KG / self._brho()
        self.sigma = optics.transport(self.sigma, optics.quadrupole(k1, self.lat.quad_length))
        self.position = center + self.lat.quad_length / 2

    # --- the beamline ----------------------------------------------------------------------------

    def run(self) -> torch.Tensor:
        x, lat = self.x, self.lat
        self._solenoid_with_correctors()
        self._cavity(lat.l0a_start, x[:, 6:7], x[:, 7:8])
        self._quad(lat.main_quads[0], x[:, 10:11])
        self._quad(lat.main_quads[1], x[:, 11:12])
        self._cavity(lat.l0b_start, x[:, 8:9], x[:, 9:10])
        for center, column in zip(lat.main_quads[2:], range(12, 16)):
            self._quad(center, x[:, column : column + 1])
        self._drift_to(lat.otr2)
        return self._observe()

    def _observe(self) -> torch.Tensor:
        w = self.weight[..., None, None]
        projected = (w * self.sigma).sum(-3)
        # normalized phase space: x' → βγ x' slice by slice, then summed
        scale = torch.ones(*self.gamma.shape, 4, dtype=torch.float64)
        scale[..., 1] = scale[..., 3] = self._beta_gamma()
        normalized = (w * self.sigma * scale[..., :, None] * scale[..., None, :]).sum(-3)

        def emittance(i: int) -> torch.Tensor:
            block = normalized[..., i : i + 2, i : i + 2]
            return torch.sqrt(torch.clamp(torch.linalg.det(block), min=0.0))

        z_mean = (self.weight * self.z).sum(-1, keepdim=True)
        sigma_z = torch.sqrt((self.weight * (self.z - z_mean) ** 2).sum(-1) + self.slice_width[:, 0] ** 2 / 12)
        # XRMS/YRMS are what the screen measures: the beam size and the imaging resolution in quadrature
        resolution = (self.sim.screen_resolution_um * 1e-6) ** 2
        return torch.stack(
            [
                torch.sqrt(projected[..., 0, 0] + resolution) * 1e6,
                torch.sqrt(projected[..., 2, 2] + resolution) * 1e6,
                sigma_z,
                emittance(0),
                emittance(2),
            ],
            dim=-1,
        )
