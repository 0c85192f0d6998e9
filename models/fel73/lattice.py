"""The fel73 beamline as a Cheetah lattice: injector exit → L1 → BC1 → L2 → BC2 → L3 → LTU → undulator.

An LCLS-like hard-X-ray line, simplified (see README.md for what is in and out). Every element is a
Cheetah element in float64. The 73 tunable quadrupoles carry their PV name and polarity in
``metadata``; every element carries its aperture (half-widths in x and y, m). Tunable quads are
built with ``k1 = 0``: their strengths come from the PV settings at tracking time.

Positive BCTRL focuses in x (Cheetah's ``k1 > 0``). The FODO quads alternate polarity, and a
quad's range keeps its polarity (models/fel73/channels.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cheetah
import torch

DTYPE = torch.float64
DESIGN_FILE = Path(__file__).with_name("design.json")  # the design settings, made by design.py
MC2_EV = 0.51099895e6
C_LIGHT = 299_792_458.0
S_BAND_HZ = 2.856e9

E_INJECTOR = 135e6  # eV, total energy at the injector exit (after L0B, as in the LCLS injector)
E_BC1 = 250e6
E_BC2 = 4.3e9
E_UNDULATOR = 13.64e9

# Beam at the injector exit (fixed): normalized emittance and Twiss.
NORM_EMITTANCE = 0.45e-6  # m·rad, both planes
ENTRANCE_TWISS = {"beta_x": 8.0, "alpha_x": -0.8, "beta_y": 5.0, "alpha_y": 0.6}

LINAC_APERTURE = (9.5e-3, 9.5e-3)  # m: S-band structure iris / quad bore radius
UNDULATOR_APERTURE = (5.5e-3, 2.5e-3)  # m: half-widths of the undulator vacuum chamber

QUAD_LENGTH = 0.108  # m, linac and injector-area quads
LTU_QUAD_LENGTH = 0.46  # m
GIRDER = 12.7  # m: one linac girder, a quad position and 12 m of accelerating structure
CAVITY_LENGTH = 12.0
GIRDER_GAP = (GIRDER - QUAD_LENGTH - CAVITY_LENGTH) / 2

# Undulator (fixed): 33 segments of 3.4 m, 3 cm period, K = 3.5, FODO quads between segments.
UNDULATOR_PERIOD = 0.03
UNDULATOR_K = 3.5
UNDULATOR_SEGMENTS = 33
UNDULATOR_SEGMENT_LENGTH = 3.4
UNDULATOR_BREAK = 0.2  # m of drift on either side of a break quad
UNDULATOR_QUAD_LENGTH = 0.074
UNDULATOR_QUAD_KL = 0.068  # 1/m, integrated strength of the break quads (f ≈ 14.7 m)

# Projected rms energy spread (eV) along the line, linear in s within a section: (at its start, at its end).
# It is the chirp that L1 and L2 put on for compression, removed in L3 (by wakefields on the machine).
# Only the chromatic kicks of the quads use it; the FEL sees the slice energy spread (fel.py).
ENERGY_SPREAD_EV = {
    "IN20": (0.2e6, 0.2e6),
    "L1": (0.2e6, 3.75e6),
    "BC1": (3.75e6, 3.75e6),
    "MATCH1": (3.75e6, 3.75e6),
    "L2": (3.75e6, 30e6),
    "BC2": (30e6, 30e6),
    "L3": (30e6, 7e6),
    "LTU": (7e6, 7e6),
}

SECTION_ORDER = ("IN20", "L1", "BC1", "MATCH1", "L2", "BC2", "L3", "LTU")


@dataclass(frozen=True)
class QuadSpec:
    name: str  # PV name, e.g. QUAD:LI22:201:BCTRL
    section: str  # one of SECTION_ORDER
    length: float  # m
    polarity: int  # +1 focuses x at positive BCTRL
    role: str  # "fodo": a periodic-lattice quad, set by a phase-advance rule; "match": fitted


def _pv(area: str, unit: int) -> str:
    return f"QUAD:{area}:{unit}:BCTRL"


class _Builder:
    """Appends elements in order, keeping their section and the tunable quads' specs."""

    def __init__(self) -> None:
        self.elements: list[cheetah.Element] = []
        self.sections: list[str] = []
        self.quads: list[QuadSpec] = []
        self._count = 0

    def _meta(self, section: str, aperture: tuple[float, float], **extra: object) -> dict:
        return {"section": section, "aperture": aperture, **extra}

    def _name(self, stem: str) -> str:
        self._count += 1
        return f"{stem}_{self._count}"

    def drift(self, length: float, section: str, aperture: tuple[float, float] = LINAC_APERTURE) -> None:
        self.elements.append(cheetah.Drift(length=torch.tensor(length, dtype=DTYPE), name=self._name("D"),
                                           metadata=self._meta(section, aperture), dtype=DTYPE))
        self.sections.append(section)

    def quad(self, spec: QuadSpec) -> None:
        self.elements.append(cheetah.Quadrupole(
            length=torch.tensor(spec.length, dtype=DTYPE), k1=torch.tensor(0.0, dtype=DTYPE),
            name=spec.name.replace(":", "_"), sanitize_name=False,
            metadata=self._meta(spec.section, LINAC_APERTURE, pv=spec.name, polarity=spec.polarity), dtype=DTYPE,
        ))
        self.sections.append(spec.section)
        self.quads.append(spec)

    def cavity(self, length: float, gain_ev: float, section: str) -> None:
        self.elements.append(cheetah.Cavity(
            length=torch.tensor(length, dtype=DTYPE), voltage=torch.tensor(gain_ev, dtype=DTYPE),
            phase=torch.tensor(0.0, dtype=DTYPE), frequency=torch.tensor(S_BAND_HZ, dtype=DTYPE),
            cavity_type="traveling_wave", name=self._name("K"), metadata=self._meta(section, LINAC_APERTURE),
            dtype=DTYPE,
        ))
        self.sections.append(section)

    def chicane(self, bend_length: float, angle: float, outer: float, centre: float, section: str) -> None:
        """Bends (+θ, −θ, −θ, +θ) with parallel faces: closed dispersion, R56 ≈ −2θ²(outer + 2/3 bend)."""
        edges = ((0.0, 1.0), (-1.0, 0.0), (0.0, -1.0), (1.0, 0.0))  # (e1, e2) in units of θ
        for i, (sign, (e1, e2)) in enumerate(zip((1, -1, -1, 1), edges)):
            self.elements.append(cheetah.Dipole(
                length=torch.tensor(bend_length, dtype=DTYPE), angle=torch.tensor(sign * angle, dtype=DTYPE),
                dipole_e1=torch.tensor(e1 * angle, dtype=DTYPE), dipole_e2=torch.tensor(e2 * angle, dtype=DTYPE),
                name=self._name("B"), metadata=self._meta(section, LINAC_APERTURE), dtype=DTYPE,
            ))
            self.sections.append(section)
            if i < 3:
                self.drift(centre if i == 1 else outer, section)


def _linac(b: _Builder, section: str, girders: list[tuple[str, int, bool]], gain_per_girder: float,
           polarity_of: dict[str, int], role: str) -> None:
    """Girders of [quad or empty slot, gap, 12 m structure, gap]; ``girders`` is (area, unit, has_quad)."""
    for area, unit, has_quad in girders:
        if has_quad:
            name = _pv(area, unit)
            b.quad(QuadSpec(name, section, QUAD_LENGTH, polarity_of[name], role))
        else:
            b.drift(QUAD_LENGTH, section)
        b.drift(GIRDER_GAP, section)
        b.cavity(CAVITY_LENGTH, gain_per_girder, section)
        b.drift(GIRDER_GAP, section)


def build_lattice() -> tuple[list[cheetah.Element], list[str], tuple[QuadSpec, ...]]:
    """The elements from the injector exit to the undulator entrance, their sections, and the 73 quads."""
    b = _Builder()

    # IN20: from the injector exit (135 MeV) to L1; four matching quads (laser heater/DL1 left out).
    names = [_pv("IN20", u) for u in (631, 651, 731, 771)]
    b.drift(1.0, "IN20")
    for i, (name, pol) in enumerate(zip(names, (1, -1, 1, -1))):
        b.quad(QuadSpec(name, "IN20", QUAD_LENGTH, pol, "match"))
        b.drift(2.5 if i < 3 else 1.0, "IN20")

    # L1: one 8.8 m S-band section to 250 MeV between QA11 and QA12, and Q21211 before BC1 (L1X left out).
    b.quad(QuadSpec(_pv("LI21", 131), "L1", QUAD_LENGTH, 1, "match"))
    b.drift(0.3, "L1")
    b.cavity(8.8, E_BC1 - E_INJECTOR, "L1")
    b.drift(0.3, "L1")
    b.quad(QuadSpec(_pv("LI21", 161), "L1", QUAD_LENGTH, -1, "match"))
    b.drift(2.0, "L1")
    b.quad(QuadSpec(_pv("LI21", 211), "L1", QUAD_LENGTH, 1, "match"))
    b.drift(1.5, "L1")

    # BC1 at 250 MeV: θ = 5.1°, R56 ≈ −39 mm.
    b.chicane(0.2, math.radians(5.1), outer=2.3, centre=1.0, section="BC1")
    b.drift(1.5, "BC1")

    # Matching from BC1 into the L2 FODO.
    for i, (unit, pol) in enumerate(zip((271, 278, 315, 335, 357), (1, -1, 1, -1, 1))):
        b.quad(QuadSpec(_pv("LI21", unit), "MATCH1", QUAD_LENGTH, pol, "match"))
        b.drift((1.5, 3.0, 3.0, 2.0, 2.0)[i], "MATCH1")

    # L2 to 4.3 GeV: 27 girders, a quad on every girder, alternating D/F (45° per 25.4 m cell).
    l2 = [("LI21", u, True) for u in range(401, 1000, 100)]
    l2 += [(area, u, True) for area in ("LI22", "LI23") for u in range(201, 1000, 100)]
    l2 += [("LI24", u, True) for u in range(201, 700, 100)]
    l2_pol = {_pv(a, u): (-1 if i % 2 == 0 else 1) for i, (a, u, _) in enumerate(l2)}
    _linac(b, "L2", l2, (E_BC2 - E_BC1) / len(l2), l2_pol, "fodo")

    # BC2 at 4.3 GeV between Q24701 and Q24901: θ = 2.0°, R56 ≈ −25 mm.
    b.quad(QuadSpec(_pv("LI24", 701), "BC2", QUAD_LENGTH, 1, "match"))
    b.drift(2.0, "BC2")
    b.chicane(0.55, math.radians(2.0), outer=9.8, centre=1.0, section="BC2")
    b.drift(2.0, "BC2")
    b.quad(QuadSpec(_pv("LI24", 901), "BC2", QUAD_LENGTH, -1, "match"))
    b.drift(2.0, "BC2")

    # L3 to 13.64 GeV: LI25–LI30, 48 girders. Quads on every other girder (45° per 50.8 m cell),
    # on every girder in LI26 (the matching sector). LI25 and LI26 quads are fitted, the rest follow the rule.
    l3: list[tuple[str, int, bool]] = []
    for sector in range(25, 31):
        for g in range(8):
            l3.append((f"LI{sector}", 201 + 100 * g, sector == 26 or g % 2 == 0))
    l3_pol: dict[str, int] = {}
    even = 0
    for area, unit, has_quad in l3:
        if not has_quad:
            continue
        if area == "LI26":
            l3_pol[_pv(area, unit)] = 1 if (unit // 100) % 2 == 0 else -1
        else:
            l3_pol[_pv(area, unit)] = 1 if even % 2 == 0 else -1
            even += 1
    gain = (E_UNDULATOR - E_BC2) / len(l3)
    _linac(b, "L3", l3[:16], gain, l3_pol, "match")
    _linac(b, "L3", l3[16:], gain, l3_pol, "fodo")

    # LTU: four matching quads into the undulator (dog-leg DL2, collimation and BSY left out).
    b.drift(4.0, "LTU")
    for i, (unit, pol) in enumerate(zip((620, 640, 660, 680), (1, -1, 1, -1))):
        b.quad(QuadSpec(_pv("LTUH", unit), "LTU", LTU_QUAD_LENGTH, pol, "match"))
        b.drift(8.0 if i < 3 else 4.0, "LTU")

    return b.elements, b.sections, tuple(b.quads)


def undulator_cell(pieces: int = 1) -> list[cheetah.Element]:
    """One FODO cell of the undulator (two segments), each segment cut into ``pieces`` for sampling."""
    elements: list[cheetah.Element] = []
    for sign in (1, -1):
        for _ in range(pieces):
            elements.append(cheetah.Undulator(
                length=torch.tensor(UNDULATOR_SEGMENT_LENGTH / pieces, dtype=DTYPE),
                period=torch.tensor(UNDULATOR_PERIOD, dtype=DTYPE), kx=torch.tensor(UNDULATOR_K, dtype=DTYPE),
                dtype=DTYPE, metadata={"aperture": UNDULATOR_APERTURE},
            ))
        k1 = sign * UNDULATOR_QUAD_KL / UNDULATOR_QUAD_LENGTH
        elements += [
            cheetah.Drift(length=torch.tensor(UNDULATOR_BREAK, dtype=DTYPE), dtype=DTYPE),
            cheetah.Quadrupole(length=torch.tensor(UNDULATOR_QUAD_LENGTH, dtype=DTYPE),
                               k1=torch.tensor(k1, dtype=DTYPE), dtype=DTYPE),
            cheetah.Drift(length=torch.tensor(UNDULATOR_BREAK, dtype=DTYPE), dtype=DTYPE),
        ]
    return elements


def entrance_beam() -> cheetah.ParameterBeam:
    """The fixed beam at the injector exit (transverse only matters; longitudinal is a parameter)."""
    gamma = E_INJECTOR / MC2_EV
    emittance = torch.tensor(NORM_EMITTANCE / gamma, dtype=DTYPE)
    return cheetah.ParameterBeam.from_twiss(
        **{k: torch.tensor(v, dtype=DTYPE) for k, v in ENTRANCE_TWISS.items()},
        emittance_x=emittance, emittance_y=emittance,
        sigma_p=torch.tensor(ENERGY_SPREAD_EV["IN20"][0] / E_INJECTOR, dtype=DTYPE),
        energy=torch.tensor(E_INJECTOR, dtype=DTYPE), dtype=DTYPE,
    )
