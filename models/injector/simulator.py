"""A multi-slice envelope simulator of the LCLS copper injector, from the cathode to the OTR2 screen.

The bunch is cut into longitudinal slices; each carries its own transverse second moments in
(x, βγx', y, βγy') (``moments.Moments``), its charge, energy and arrival time, and the screen sees the
charge-weighted sum. Emittance growth and its compensation come out of the slice dynamics.

Physics included
----------------
* Laser and cathode: R_DIST is the σ of a radial Gaussian cut at 2.34 σ (the public IMPACT-T model's
  distgen input cuts at 1.5 σ), so the rms spot is 0.901 R_DIST; the pulse is a Tukey window of length
  1.65 × the FWHM PV whose taper (0.79) makes its FWHM the PV; thermal emittance from a mean transverse
  energy of 0.81 eV (1.26 µm per mm of rms spot).
* Gun (``gun``): a 1.6-cell π-mode standing wave integrated from the cathode (RK4 for γ and time; the
  paraxial RF force (r/2)(∂ℰ/∂z + (β/c)∂ℰ/∂t) on the envelope), scaled so its crest gives 6.13 MeV;
  the bunch centre launched at 35.9° from the zero crossing, each slice at its own phase (RF emittance).
* SOL1 as a continuous field (cos² ends, flat over 25 % of its 0.194 m effective length; peak
  0.51427 T per kG·m), integrated in its Larmor frame from the cathode, where the field is zero as
  with the bucking coil; CQ01 and SQ01 (0.21 m effective length, peak 0.47619 T/m per kG) share its
  centre at 0.196 m and are seen turned by the Larmor angle; the beam turns back to the lab at the end
  of the field. A slice's rotation depends on its energy.
* Space charge: every slice a uniform disk of the rms-equivalent radius; the near-axis radial and the
  on-axis longitudinal fields at each slice are summed over all slices in the bunch's rest frame
  (uniform cylinders), while γ < 40; beyond, the long-beam field of the slice's own line density. The
  transverse kick is that of a uniform elliptical slice of any tilt. The longitudinal field changes the
  slices' energies once the pulse has left the cathode (debunching).
* L0A and L0B as 3 m travelling-wave structures (Cheetah's model): focusing γ'/2γ at the entrance
  coupler, defocusing at the exit, pure acceleration in between; each slice gains V cos φ at its own
  RF phase (0 = crest); velocity differences change the arrival times all along.
* Thick quadrupoles QA01–QE04 (0.108 m, −0.92593 T/m per kG) at the public IMPACT-T deck's field
  centres, each slice at its own momentum (chromatic); drifts to OTR2 at 14.236 m.
* Apertures: the 16 mm quad bores, the 11.6 mm irises at the linacs' ends and a 10 mm vacuum pipe along
  the drifts and at OTR2 cut each slice (as the equal-area square) and lose its charge; what passes is
  taken as Gaussian again.
* XRMS/YRMS add a 30 µm screen resolution in quadrature.

Fitted parameters, and the public IMPACT-T run
----------------------------------------------
The public facts leave six parameters open that shape the landscape: SOL1's flat share, the gun's
energy and launch phase, the MTE, the laser's cut and the narrowest pipe. They are fitted jointly,
within physical ranges, to the published surrogate's landscape (``physics_fit``: its sizes at the
defaults and f's median and 95th percentile on the paper's three boxes); one at a time none of them
gets there. Two land outside the public facts: the MTE (0.81 eV where the reference gives about 0.4;
it lies at the upper end of copper cathodes' measured thermal emittance, and gives εn 0.94 / 1.09 µm at
the defaults against the reference's 0.5–0.6; with εn among the targets and the MTE near 0.4 eV the fit
met 8 of 10 figures at best: benchmarks/results/injector-fit-emittance) and the pipe, at the low end of
its range, narrower than the irises. ``impact_check`` compares the part from the cathode to L0A with
the public lume-impact LCLS injector run (250 pC, σxy 0.4 mm cut at 1.5 σ, 7.5 ps Tukey, SOL1 0.243 T;
its fort.24/26). What each choice changes: benchmarks/results/injector-landscape/table.md (``python -m
benchmarks.injector_landscape``).

Left out
--------
Non-linear space charge and the emittance it causes, image charges and the emission itself (the
longitudinal field acts from 1 mm on), slices overtaking one another (their spacing is held at a
quarter of the initial one), wakefields, CSR, the laser heater chicane and TCAV (drifts here, as in
IMPACT-T), dispersion and misalignments, the linacs' phase slippage, fringe-field shapes of the quads,
and the Schottky effect. It is an envelope model, not IMPACT-T: a 2000-setting batch takes about 1 s
of one core (benchmarks/results/injector-landscape).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import torch

from models.base import MachineModel
from models.injector import gun as gun_field
from models.injector.channels import INJECTOR_INPUTS, INJECTOR_OUTPUTS
from models.injector.moments import Moments, circle_as_square, quadrupole

MC2_EV = gun_field.MC2_EV
C_LIGHT = gun_field.C_LIGHT
OMEGA = gun_field.OMEGA
ALFVEN_A = 17_045.0
E_OVER_MC = C_LIGHT / MC2_EV  # e/(mc) in 1/(T·m): P = βγ x' changes by (e/mc) ∫ B dz

# PV unit → simulation unit (reference table)
SOLENOID_T_PER_KGM = 0.51427  # peak field of SOL1 per kG·m of field integral
CORRECTOR_T_PER_M_PER_KG = -0.47619  # peak gradient of CQ01/SQ01 (0.21 m effective length)
MAIN_QUAD_T_PER_M_PER_KG = -0.92593  # gradient of the 0.108 m main quads
FWHM_TO_TUKEY = 1.65


@dataclass(frozen=True)
class Lattice:
    """Element positions (m from the cathode), as in the public IMPACT-T model of the injector."""

    solenoid_center: float = 0.196
    # SOL1's field integral per peak field (0.1 T·m per kG·m over 0.51427 T per kG·m)
    solenoid_effective_length: float = 0.1 / SOLENOID_T_PER_KGM
    # the fraction of that length over which SOL1's field is flat (cos² ends); fitted (physics_fit; the public
    # IMPACT-T run's envelope asks for 0.3)
    solenoid_flat: float = 0.2496
    corrector_effective_length: float = 0.21
    l0a: tuple[float, float] = (1.485, 4.527856)
    l0b: tuple[float, float] = (5.328756, 8.371612)
    # quad centres: the model's element starts plus half its 0.204 m (QE01: 0.1912 m, QE03: 0.178 m) field region
    main_quads: tuple[float, ...] = (4.854856, 5.182856, 8.493212, 8.894725, 11.56652, 11.972919)
    quad_length: float = 0.108
    quad_bore: float = 0.016
    iris_radius: float = 0.0116
    otr2: float = 14.236304
    # the narrowest vacuum pipe, cutting the beam along the drifts (after each space-charge step) and at
    # OTR2; fitted (physics_fit) at the low end of its range, below the irises; None: no pipe
    beam_pipe_radius: float | None = 0.010


@dataclass(frozen=True)
class Gun:
    """The photo-injector's fixed parts: the cathode, the laser's shape, the gun's energy."""

    # the peak field gives this total energy at the phase of highest energy; the bunch centre is launched
    # this far from the field's zero crossing, below that crest (the LCLS gun runs near 30°); with the
    # cathode's MTE and the laser's cut, fitted to the published surrogate's landscape (physics_fit)
    crest_energy_mev: float = 6.1277
    launch_phase_deg: float = 35.93
    mte_ev: float = 0.8108
    # the longitudinal space-charge field acts once the whole pulse has left the cathode; before, the
    # emission and the cathode's image charge (not modelled) decide the bunch's shape
    emitted_beyond_m: float = 1e-3
    # R_DIST is the σ of a radial Gaussian cut at this many σ (the laser's aperture; 1.5 in the public
    # IMPACT-T model's distgen input)
    laser_cutoff_sigmas: float = 2.3428
    # the Tukey pulse's tapered fraction that makes its FWHM the PV when its length is 1.65 × FWHM
    tukey_ratio: float = 2 * (1 - 1 / FWHM_TO_TUKEY)


def truncated_gaussian_rms(cutoff_sigmas: float) -> float:
    """rms of x per σ for a round Gaussian cut at radius cutoff·σ.

    ⟨r²⟩ = 2σ²(1 − u e⁻ᵘ/(1 − e⁻ᵘ)) with u = cutoff²/2, and ⟨x²⟩ = ⟨r²⟩/2."""
    u = cutoff_sigmas**2 / 2
    return math.sqrt(1 - u * math.exp(-u) / (1 - math.exp(-u)))


def bell(z: float, center: float, effective_length: float, flat: float = 0.0) -> float:
    """A field profile of unit peak whose integral is ``effective_length``: flat over the central fraction
    ``flat`` of that length, with cos² ends; zero beyond ``bell_extent``."""
    u = max(abs(z - center) - flat * effective_length / 2, 0.0) / ((1 - flat) * effective_length)
    return math.cos(math.pi / 2 * u) ** 2 if u < 1 else 0.0


def bell_extent(effective_length: float, flat: float = 0.0) -> float:
    """Half-width of the region where ``bell`` is non-zero."""
    return flat * effective_length / 2 + (1 - flat) * effective_length


class InjectorSimulator(MachineModel):
    """The LCLS injector in PV units: ``[..., 16]`` inputs → ``[..., 5]`` (XRMS, YRMS µm, σz m, εn m·rad)."""

    def __init__(
        self,
        lattice: Lattice = Lattice(),
        gun: Gun = Gun(),
        n_slices: int = 11,
        gun_steps: int = 96,
        solenoid_step_m: float = 0.01,
        sc_step_m: float = 0.05,
        space_charge: bool = True,
        kernel_gamma: float = 40.0,
        apertures: bool = True,
        screen_resolution_um: float = 30.0,
    ):
        super().__init__(INJECTOR_INPUTS, INJECTOR_OUTPUTS)
        if n_slices < 1 or gun_steps < 2:
            raise ValueError(f"n_slices must be ≥ 1 and gun_steps ≥ 2, got {n_slices} and {gun_steps}")
        self.lattice, self.gun = lattice, gun
        self.n_slices, self.gun_steps = n_slices, gun_steps
        self.solenoid_step_m, self.sc_step_m = solenoid_step_m, sc_step_m
        self.space_charge, self.kernel_gamma, self.apertures = space_charge, kernel_gamma, apertures
        self.screen_resolution_um = screen_resolution_um
        self.gun_field, self.crest_phase = gun_field.phase_and_scale(gun.crest_energy_mev * 1e6, gun.mte_ev, gun_steps)
        self.gun_phase = math.radians(gun.launch_phase_deg)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=torch.float64)
        if x.shape[-1] != len(self.inputs):
            raise ValueError(f"expected [..., {len(self.inputs)}] inputs, got shape {tuple(x.shape)}")
        batch = x.shape[:-1]
        y = _Tracker(self, x.reshape(-1, x.shape[-1])).run()
        return y.reshape(*batch, len(self.outputs))


def _tukey(t: torch.Tensor, length: torch.Tensor, ratio: float) -> torch.Tensor:
    flat = (1 - ratio) * length / 2
    u = torch.clamp((t.abs() - flat) / (ratio * length / 2), 0.0, 1.0)
    return torch.where(t.abs() <= length / 2, 0.5 * (1 + torch.cos(math.pi * u)), torch.zeros_like(t))


class _Tracker:
    """One pass of a batch of settings through the beamline; slices live in the last dimension."""

    def __init__(self, sim: InjectorSimulator, x: torch.Tensor):
        self.sim, self.lat, self.gun, self.x = sim, sim.lattice, sim.gun, x
        n = sim.n_slices
        length = x[:, 1:2] * 1e-12 * FWHM_TO_TUKEY
        # equal time bins across the Tukey pulse, head (earliest) first; charge from the profile in each bin
        edges = torch.linspace(-0.5, 0.5, n + 1, dtype=torch.float64)
        sub = torch.linspace(0, 1, 9, dtype=torch.float64)[:-1] + 1 / 16
        points = (edges[:-1, None] + (edges[1:] - edges[:-1])[:, None] * sub) * length[..., None]
        share = _tukey(points, length[..., None], self.gun.tukey_ratio).mean(-1)
        self.charge = x[:, 2:3] * 1e-9 * share / share.sum(-1, keepdim=True)  # C per slice
        self.bin = length / n  # s, each slice's duration at emission
        self.emit = (edges[:-1] + edges[1:]) / 2 * length  # s, emission time of each slice
        self.phase0 = sim.gun_phase + OMEGA * self.emit
        spot = x[:, 0:1] * 1e-6 * truncated_gaussian_rms(self.gun.laser_cutoff_sigmas)
        self.gamma, self.flight = gun_field.start(sim.gun_field, self.phase0, self.gun.mte_ev)
        thermal = torch.full_like(self.emit, self.gun.mte_ev / MC2_EV)  # ⟨Px²⟩ = MTE / mc²
        self.beam = Moments.round((spot**2).expand_as(self.emit).clone(), thermal)
        self.larmor = torch.zeros_like(self.emit)
        self.z = gun_field.START

    # --- the bunch ---------------------------------------------------------------------------------

    def _beta_gamma(self) -> torch.Tensor:
        return torch.sqrt(self.gamma**2 - 1.0)

    def _arrival(self) -> torch.Tensor:
        return self.emit + self.flight

    def _weights(self) -> torch.Tensor:
        return self.charge / self.charge.sum(-1, keepdim=True)

    def _space_charge(self, ds: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
        """The linear space-charge kick of every slice over ``ds`` (Px −= kxx x + kxy y, …), or None
        without space charge; the longitudinal field changes the slices' energies on the way.

        Each slice is a uniform disk of the rms-equivalent radius, as long as its share of the bunch;
        the near-axis radial and on-axis longitudinal fields at a slice are summed over all slices in
        the bunch's rest frame (uniform cylinders). The transverse kick is the long-beam kick of a
        uniform elliptical slice (any tilt) at the slice's own line density, scaled by the ratio of the
        summed field to that slice's own long-beam field."""
        if not self.sim.space_charge:
            return None
        m, bg = self.beam, self._beta_gamma()
        beta = bg / self.gamma
        arrival = self._arrival()
        # each slice's duration from the spacing of arrival times (bunching changes it); slices that
        # would overtake one another (wave breaking, beyond a slice model) keep a quarter of theirs
        spacing = torch.gradient(arrival, dim=-1)[0].abs() if arrival.shape[-1] > 1 else self.bin.expand_as(arrival)
        spacing = torch.maximum(spacing, self.bin / 4)
        form, longitudinal = self._fields(arrival, spacing, bg)
        strength = self.charge / spacing / (ALFVEN_A * beta**2 * self.gamma**2) * form * ds
        s = torch.sqrt(torch.clamp(m.xx * m.yy - m.xy**2, min=1e-30))
        axx, ayy = m.xx + s, m.yy + s
        c = strength / (axx * ayy - m.xy**2)
        if self.z > self.gun.emitted_beyond_m:
            self.gamma = self.gamma + longitudinal * ds
        return -c * ayy, c * m.xy, -c * axx

    def _sc_kick(self, ds: float) -> None:
        kick = self._space_charge(ds)
        if kick is not None:
            self.beam = self.beam.kick(*kick)

    def _fields(self, arrival: torch.Tensor, spacing: torch.Tensor, bg: torch.Tensor,
                ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per slice: the near-axis radial field from all slices per the long-beam field of the slice's
        own line density, and dγ/dz from the on-axis longitudinal field (head pushed forward).

        Slice j fills the rest-frame interval between the midpoints to its neighbours with line density
        λj; the fields at slice i are those of uniform disks of slice i's radius R (near-axis):
        Er/r ∝ Σ λj [u/√(R²+u²)] and Ez ∝ Σ λj [|u| − √(R²+u²)] over each interval's ends u."""
        if float(self.gamma.detach().min()) > self.sim.kernel_gamma:
            # a long bunch: each slice sees its own line density, and the longitudinal field is negligible
            return torch.ones_like(arrival), torch.zeros_like(arrival)
        radius2 = 2 * (self.beam.xx + self.beam.yy)  # uniform-disk radius² of the rms-equivalent beam
        # the bunch's rest frame: slices a time Δt apart are βγcΔt apart, at the bunch's mean βγ
        bg = (self._weights() * bg).sum(-1, keepdim=True)
        pos = -bg * C_LIGHT * (arrival - arrival.mean(-1, keepdim=True))  # head ahead, m
        half = bg * C_LIGHT * spacing / 2
        mid = (pos[..., 1:] + pos[..., :-1]) / 2
        edges = torch.cat([pos[..., :1] + half[..., :1], mid, pos[..., -1:] - half[..., -1:]], -1)
        width = torch.maximum((edges[..., :-1] - edges[..., 1:]).abs(), bg * C_LIGHT * self.bin / 4)
        density = self.charge / width  # rest-frame line density, C/m
        # summing by parts, Σj λj [f(e_j) − f(e_j+1)] = Σk f(e_k) (λk − λk−1), with λ−1 = λn = 0
        zero = torch.zeros_like(density[..., :1])
        steps = (torch.cat([density, zero], -1) - torch.cat([zero, density], -1))[..., :, None]
        # the [slices × edges] kernels cost most of a run: single precision when no gradient is taken
        # (they are smooth; the outputs move by ~1e-7), double precision for gradients
        kernel = arrival.dtype if torch.is_grad_enabled() else torch.float32
        u = edges.to(kernel)[..., None, :] - pos.to(kernel)[..., :, None]  # [.., field slice i, edge k]
        r2 = radius2.to(kernel)[..., None]
        root = torch.sqrt(r2 + u * u)
        radial = torch.matmul(u / root, steps.to(kernel))[..., 0].to(arrival.dtype)
        # |u| − √(R² + u²), written without the cancellation
        axial = -torch.matmul(r2 / (u.abs() + root), steps.to(kernel))[..., 0].to(arrival.dtype)
        form = 0.5 * radial / density
        # Ez = Σ λ/(2π ε0 R²) […]; dγ/dz = e Ez / mc², with e/(2π ε0 mc²) = 2c/I_A
        longitudinal = -2 * C_LIGHT / ALFVEN_A * axial / radius2
        return form, longitudinal

    def _clip(self, radius: float) -> None:
        if not self.sim.apertures:
            return
        self.beam, transmitted = self.beam.clip(circle_as_square(radius))
        self.charge = self.charge * transmitted

    # --- the gun and SOL1, in SOL1's Larmor frame --------------------------------------------------

    def _magnets(self, z: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The kick per unit length (Px −= kxx x + kxy y, …) of SOL1 and its correctors at z, in the
        Larmor frame, and SOL1's field (T) there."""
        lat, bg = self.lat, self._beta_gamma()
        field = SOLENOID_T_PER_KGM * self.x[:, 3:4] * bell(z, lat.solenoid_center, lat.solenoid_effective_length,
                                                            lat.solenoid_flat)
        focus = (E_OVER_MC * field / 2) ** 2 / bg  # Larmor-frame focusing of the solenoid, both planes
        profile = -E_OVER_MC * CORRECTOR_T_PER_M_PER_KG * bell(z, lat.solenoid_center, lat.corrector_effective_length)
        # a normal quad tilted by τ kicks as g[[cos 2τ, sin 2τ], [sin 2τ, −cos 2τ]] (electrons: g = −(e/mc) G);
        # the Larmor frame turns the lab-fixed CQ01 (τ = 0) and SQ01 (τ = π/4) by θ
        g_normal, g_skew = profile * self.x[:, 4:5], profile * self.x[:, 5:6]
        c2, s2 = torch.cos(2 * self.larmor), torch.sin(2 * self.larmor)
        kxx = g_normal * c2 - g_skew * s2
        kxy = g_normal * s2 + g_skew * c2
        return focus + kxx, kxy, focus - kxx, field

    def _kick(self, ds: float, rf: torch.Tensor | None = None) -> torch.Tensor:
        """SOL1, its correctors, the gun's RF (``rf``: κ per unit offset) and space charge over ``ds``,
        as one thin kick (they all act on positions only); returns SOL1's Larmor rate dθ/dz here."""
        kxx, kxy, kyy, field = self._magnets(self.z)
        if rf is not None:
            kxx, kyy = kxx + rf, kyy + rf
        kxx, kxy, kyy = kxx * ds, kxy * ds, kyy * ds
        sc = self._space_charge(ds)
        if sc is not None:
            kxx, kxy, kyy = kxx + sc[0], kxy + sc[1], kyy + sc[2]
        self.beam = self.beam.kick(kxx, kxy, kyy)
        return E_OVER_MC * field / (2 * self._beta_gamma())

    def _gun(self) -> None:
        sim = self.sim
        z = gun_field.grid(sim.gun_steps)
        dz = [b - a for a, b in itertools.pairwise(z)]

        def kick(ds: float) -> torch.Tensor:
            rf = gun_field.rf_focusing(self.z, self.gamma, self.flight, sim.gun_field, self.phase0)
            return self._kick(ds, rf)

        rate = kick(dz[0] / 2)
        for i in range(sim.gun_steps):
            inv_bg = 1 / self._beta_gamma()
            self.gamma, self.flight = gun_field.rk4(z[i], z[i + 1], self.gamma, self.flight, sim.gun_field, self.phase0)
            self.z = z[i + 1]
            self.beam = self.beam.drift(dz[i] / 2 * (inv_bg + 1 / self._beta_gamma()))
            # the Larmor angle by the trapezoid rule; the kick's rate is the one at the new node
            before = rate
            rate = kick(dz[i] / 2 + (dz[i + 1] / 2 if i + 1 < sim.gun_steps else 0.0))
            self.larmor = self.larmor + dz[i] / 2 * (before + rate)

    def _solenoid(self) -> None:
        """From the gun exit through SOL1's and its correctors' fields, then back to the lab frame."""
        lat = self.lat
        end = lat.solenoid_center + max(bell_extent(lat.solenoid_effective_length, lat.solenoid_flat),
                                        bell_extent(lat.corrector_effective_length))
        steps = max(1, math.ceil((end - self.z) / self.sim.solenoid_step_m))
        start, ds = self.z, (end - self.z) / steps
        inv_bg = 1 / self._beta_gamma()
        rate = self._kick(ds / 2)
        for i in range(steps):
            self._drift(ds, inv_bg)
            self.z = start + ds * (i + 1)
            before = rate
            rate = self._kick(ds if i + 1 < steps else ds / 2)
            self.larmor = self.larmor + ds / 2 * (before + rate)
        # lab = the Larmor frame turned by the rotation the slice has accumulated
        self.beam = self.beam.rotate(self.larmor)

    # --- the linac -----------------------------------------------------------------------------------

    def _drift(self, ds: float, inv_bg: torch.Tensor) -> None:
        self.beam = self.beam.drift(ds * inv_bg)
        self.flight = self.flight + ds / (C_LIGHT * torch.sqrt(1 - self.gamma**-2))

    def _sc_step(self) -> float:
        """Space-charge step length: it weakens as 1/γ², and steps grow with γ."""
        return self.sim.sc_step_m * float(self.gamma.detach().min()) / (self.sim.gun.crest_energy_mev * 1e6 / MC2_EV)

    def _drift_to(self, end: float) -> None:
        length = end - self.z
        if length < -1e-9:
            raise ValueError(f"element at {end} m overlaps the previous one ending at {self.z} m")
        if length <= 0:
            return
        steps = max(1, math.ceil(length / self._sc_step()))
        ds = length / steps
        inv_bg = 1 / self._beta_gamma()
        self._sc_kick(ds / 2)
        for i in range(steps):
            self._drift(ds, inv_bg)
            self._sc_kick(ds if i + 1 < steps else ds / 2)
            if self.lat.beam_pipe_radius is not None:  # after every step: 5 cm at the gun, ~1 m at 135 MeV
                self._clip(self.lat.beam_pipe_radius)
        self.z = end

    def _cavity(self, span: tuple[float, float], amplitude_mv: torch.Tensor, phase_deg: torch.Tensor) -> None:
        """A travelling-wave structure (Cheetah's model, Rosenzweig–Serafini): the couplers' fields focus
        at the entrance and defocus at the exit by γ'/2γ; the body only accelerates (no ponderomotive
        focusing for the synchronous wave). Slices gain V cos φ at their own RF phase."""
        start, end = span
        self._drift_to(start)
        self._clip(self.lat.iris_radius)
        arrival = self._arrival()
        w = self._weights()
        phase = torch.deg2rad(phase_deg) + OMEGA * (arrival - (w * arrival).sum(-1, keepdim=True))
        gain = amplitude_mv * 1e6 / MC2_EV * torch.cos(phase)
        length = end - start
        slope = gain / length  # γ' (1/m)
        edge = torch.sqrt(1 - self.gamma**-2) * slope / 2
        self.beam = self.beam.kick(edge, torch.zeros_like(edge), edge)
        # steps that grow with γ, as in the drifts: ln(γf/γi) γ_gun / (γ' · sc step) of them
        growth = float(torch.log(torch.clamp((self.gamma + gain) / self.gamma, min=1.0)).detach().max())
        scale = self.sim.gun.crest_energy_mev * 1e6 / MC2_EV / self.sim.sc_step_m
        steps = max(2, math.ceil(growth * scale / max(float(slope.detach().abs().mean()), 1e-9)))
        ds = length / steps
        safe = torch.where(slope.abs() > 1e-9, slope, torch.full_like(slope, 1e-9))
        self._sc_kick(ds / 2)
        for i in range(steps):
            g0, g1 = self.gamma, self.gamma + slope * ds
            # ∫ dz/βγ and ∫ dz/βc along a linear ramp of γ
            self.beam = self.beam.drift((torch.acosh(g1) - torch.acosh(g0)) / safe)
            self.flight = self.flight + (torch.sqrt(g1**2 - 1) - torch.sqrt(g0**2 - 1)) / (C_LIGHT * safe)
            self.gamma = g1
            self.z = start + ds * (i + 1)
            self._sc_kick(ds if i + 1 < steps else ds / 2)
        edge = torch.sqrt(1 - self.gamma**-2) * slope / 2
        self.beam = self.beam.kick(-edge, torch.zeros_like(edge), -edge)
        self._clip(self.lat.iris_radius)
        self.z = end

    def _quad(self, center: float, pv_kg: torch.Tensor) -> None:
        half = self.lat.quad_length / 2
        self._drift_to(center - half)
        self._clip(self.lat.quad_bore)
        bg = self._beta_gamma()
        # k1 = −eG/p for electrons (x'' = −k1 x): a positive PV focuses in x
        k1 = -E_OVER_MC * MAIN_QUAD_T_PER_M_PER_KG * pv_kg / bg
        mx, my = quadrupole(k1, self.lat.quad_length, bg)
        self.beam = self.beam.planes(mx, my)
        self.flight = self.flight + self.lat.quad_length / (C_LIGHT * torch.sqrt(1 - self.gamma**-2))
        self.z = center + half

    # --- the beamline ----------------------------------------------------------------------------

    def run(self) -> torch.Tensor:
        x, lat = self.x, self.lat
        self._gun()
        self._solenoid()
        self._cavity(lat.l0a, x[:, 6:7], x[:, 7:8])
        self._quad(lat.main_quads[0], x[:, 10:11])
        self._quad(lat.main_quads[1], x[:, 11:12])
        self._cavity(lat.l0b, x[:, 8:9], x[:, 9:10])
        for center, column in zip(lat.main_quads[2:], range(12, 16)):
            self._quad(center, x[:, column : column + 1])
        self._drift_to(lat.otr2)
        return self._observe()

    def _observe(self) -> torch.Tensor:
        w = self._weights()
        projected = self.beam.weighted_sum(w)
        emit_x, emit_y = projected.emittances()
        arrival = self._arrival()
        mean = (w * arrival).sum(-1, keepdim=True)
        sigma_t = torch.sqrt((w * (arrival - mean) ** 2).sum(-1) + (w * self.bin**2).sum(-1) / 12)
        # XRMS/YRMS are what the screen measures: the beam size and the imaging resolution in quadrature
        resolution = (self.sim.screen_resolution_um * 1e-6) ** 2
        return torch.stack(
            [
                torch.sqrt(projected.xx + resolution) * 1e6,
                torch.sqrt(projected.yy + resolution) * 1e6,
                C_LIGHT * sigma_t,
                emit_x,
                emit_y,
            ],
            dim=-1,
        )
