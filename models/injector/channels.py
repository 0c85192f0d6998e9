"""The LCLS injector's interface: the 16 inputs and 5 outputs of the published surrogate, in PV units,
and the paper's two tuning problems (its 13-variable simulation study and 9-variable experiment)."""

from __future__ import annotations

import torch

from models.base import Channel

SOLENOID = "SOLN:IN20:121:BCTRL"
CQ01 = "QUAD:IN20:121:BCTRL"
SQ01 = "QUAD:IN20:122:BCTRL"
MAIN_QUADS = (
    "QUAD:IN20:361:BCTRL",  # QA01
    "QUAD:IN20:371:BCTRL",  # QA02
    "QUAD:IN20:425:BCTRL",  # QE01
    "QUAD:IN20:441:BCTRL",  # QE02
    "QUAD:IN20:511:BCTRL",  # QE03
    "QUAD:IN20:525:BCTRL",  # QE04
)
XRMS = "OTRS:IN20:571:XRMS"
YRMS = "OTRS:IN20:571:YRMS"

INJECTOR_INPUTS: tuple[Channel, ...] = (
    Channel(
        name="CAMR:IN20:186:R_DIST",
        unit="um",
        low=210.2,
        high=500.0,
        default=423.87,
        description="laser spot size (rms) on the cathode",
    ),
    Channel(
        name="Pulse_length", unit="ps", low=1.818, high=7.272, default=1.855, description="laser pulse length (FWHM)"
    ),
    Channel(name="FBCK:BCI0:1:CHRG_S", unit="nC", low=0.25, high=0.25, default=0.25, description="bunch charge"),
    Channel(name=SOLENOID, unit="kG*m", low=0.3774, high=0.4984, default=0.47797, description="gun solenoid SOL1"),
    Channel(
        name=CQ01, unit="kG", low=-0.021, high=0.021, default=-0.0015, description="normal corrector quad CQ01 in SOL1"
    ),
    Channel(
        name=SQ01, unit="kG", low=-0.021, high=0.021, default=-0.00069, description="skew corrector quad SQ01 in SOL1"
    ),
    Channel(name="ACCL:IN20:300:L0A_ADES", unit="MV", low=58.0, high=58.0, default=58.0, description="L0A amplitude"),
    Channel(name="ACCL:IN20:300:L0A_PDES", unit="deg", low=-25.0, high=10.0, default=-9.536, description="L0A phase"),
    Channel(name="ACCL:IN20:400:L0B_ADES", unit="MV", low=70.0, high=70.0, default=70.0, description="L0B amplitude"),
    Channel(name="ACCL:IN20:400:L0B_PDES", unit="deg", low=-25.0, high=10.0, default=9.856, description="L0B phase"),
    Channel(name=MAIN_QUADS[0], unit="kG", low=-4.318, high=-1.080, default=-2.0006, description="QA01"),
    Channel(name=MAIN_QUADS[1], unit="kG", low=1.091, high=4.310, default=2.0006, description="QA02"),
    # QE01's default sits on its range's upper edge: both are rounded alike (-1.08076), or the default falls outside.
    Channel(name=MAIN_QUADS[2], unit="kG", low=-7.5598, high=-1.08076, default=-1.08076, description="QE01"),
    Channel(name=MAIN_QUADS[3], unit="kG", low=-1.078, high=7.560, default=-0.1794, description="QE02"),
    Channel(name=MAIN_QUADS[4], unit="kG", low=-1.079, high=7.558, default=2.8522, description="QE03"),
    Channel(name=MAIN_QUADS[5], unit="kG", low=-7.558, high=-1.080, default=-3.2184, description="QE04"),
)

# Output defaults are the simulator's values at the default inputs; ranges are what a screen shows.
INJECTOR_OUTPUTS: tuple[Channel, ...] = (
    Channel(name=XRMS, unit="um", low=0.0, high=20000.0, default=262.0, description="horizontal rms size at OTR2"),
    Channel(name=YRMS, unit="um", low=0.0, high=20000.0, default=143.0, description="vertical rms size at OTR2"),
    Channel(name="sigma_z", unit="m", low=0.0, high=0.01, default=3.6e-4, description="rms bunch length at OTR2"),
    Channel(name="norm_emit_x", unit="m*rad", low=0.0, high=1e-4, default=9.4e-7, description="normalized emittance x"),
    Channel(name="norm_emit_y", unit="m*rad", low=0.0, high=1e-4, default=1.1e-6, description="normalized emittance y"),
)

# The paper's objective, f = sqrt(σx² + σy²) + |σx − σy| in mm, over the OTR2 sizes (µm).
LCLS_OBJECTIVE = "sqrt(sx**2 + sy**2) + abs(sx - sy)"
LCLS_OBJECTIVE_ALIASES = {"sx": XRMS, "sy": YRMS}
OBJECTIVE_UM_TO_MM = 1e-3  # f of the sizes in µm, times this, is f in mm (f is homogeneous of degree 1)


def objective_mm(y: torch.Tensor) -> torch.Tensor:
    """The paper's f = √(σx² + σy²) + |σx − σy| in mm, from outputs whose first two are XRMS, YRMS in µm."""
    sx, sy = y[..., 0] * 1e-3, y[..., 1] * 1e-3
    return torch.sqrt(sx**2 + sy**2) + (sx - sy).abs()


# Table "LCLS Simulation Parameter Ranges" of the paper: the 13 free variables (charge and the two
# amplitudes are fixed there). The paper rounds the solenoid and QE04 limits a little outside the
# machine's own (0.377 < 0.3774, -7.560 < -7.5598 and -7.558); those edges would be refused by the IOC, so the
# ranges below are the paper's clipped to the channel limits.
_PAPER_THIRTEEN_D: dict[str, tuple[float, float]] = {
    "CAMR:IN20:186:R_DIST": (210.2, 500.0),
    "Pulse_length": (1.818, 7.272),
    SOLENOID: (0.377, 0.498),
    CQ01: (-0.021, 0.021),
    SQ01: (-0.021, 0.021),
    "ACCL:IN20:300:L0A_PDES": (-25.0, 10.0),
    "ACCL:IN20:400:L0B_PDES": (-25.0, 10.0),
    MAIN_QUADS[0]: (-4.318, -1.080),
    MAIN_QUADS[1]: (1.091, 4.310),
    MAIN_QUADS[2]: (-7.560, -1.081),
    MAIN_QUADS[3]: (-1.078, 7.560),
    MAIN_QUADS[4]: (-1.079, 7.558),
    MAIN_QUADS[5]: (-7.560, -1.080),
}

_LIMITS = {c.name: (c.low, c.high) for c in INJECTOR_INPUTS}
THIRTEEN_D_RANGES: dict[str, tuple[float, float]] = {
    name: (max(lo, _LIMITS[name][0]), min(hi, _LIMITS[name][1])) for name, (lo, hi) in _PAPER_THIRTEEN_D.items()
}

# The paper's simulation study (its Figs. "imperfect models" and "recovery"): the text fixes the laser
# spot size, pulse length and charge, and the range table pins both cavity amplitudes, so 11 of the 13
# are free; the fixed inputs stay at the model's defaults.
SIMULATION_STUDY_RANGES: dict[str, tuple[float, float]] = {
    name: r for name, r in THIRTEEN_D_RANGES.items() if name not in ("CAMR:IN20:186:R_DIST", "Pulse_length")
}

# Table "LCLS Experimental Parameter Ranges": the 9-variable online problem (laser, charge and RF fixed).
NINE_D_RANGES: dict[str, tuple[float, float]] = {
    SOLENOID: (0.479, 0.481),
    CQ01: (-0.015, 0.019),
    SQ01: (-0.021, 0.006),
    MAIN_QUADS[0]: (-4.318, -2.080),
    MAIN_QUADS[1]: (1.272, 3.846),
    MAIN_QUADS[2]: (-3.707, -1.081),
    MAIN_QUADS[3]: (-1.078, 3.341),
    MAIN_QUADS[4]: (0.034, 6.944),
    MAIN_QUADS[5]: (-5.479, -1.080),
}
