"""fel73's PV interface: the 73 quad settings (kG) in, the FEL pulse energy and diagnostics out.

Defaults are the design optics (design.json, made by models/fel73/design.py). A quad's range is its
design value ± RANGE_FRACTION of its magnitude: it keeps the design polarity (the power supply's
sign) and spans what an operator would scan around a working point.
"""

from __future__ import annotations

import json
from collections.abc import Mapping

from models.base import Channel
from models.fel73.lattice import DESIGN_FILE, build_lattice

RANGE_FRACTION = 0.2

PULSE_ENERGY = "GDET:FEE1:241:ENRC"

_ROLE = {"fodo": "FODO quad (phase-advance rule)", "match": "matching quad (fitted)"}


def _design() -> dict[str, float]:
    return json.loads(DESIGN_FILE.read_text())


def _inputs() -> tuple[Channel, ...]:
    design = _design()
    _, _, quads = build_lattice()
    missing = [q.name for q in quads if q.name not in design]
    if missing or len(design) != len(quads):
        raise ValueError(f"{DESIGN_FILE} does not hold the lattice's {len(quads)} quads; missing {missing}")
    channels = []
    for q in quads:
        value = design[q.name]
        half = RANGE_FRACTION * abs(value)
        sense = "focusing" if value > 0 else "defocusing"
        channels.append(Channel(
            name=q.name, unit="kG", low=round(value - half, 4), high=round(value + half, 4), default=value,
            description=f"{q.section} {_ROLE[q.role]}, {sense} in x, {q.length} m, integrated gradient",
        ))
    return tuple(channels)


FEL73_INPUTS: tuple[Channel, ...] = _inputs()

# (name, unit, low, high, description); defaults are the simulator's values at the design (simulator.py).
OUTPUT_SPECS: tuple[tuple[str, str, float, float, str], ...] = (
    (PULSE_ENERGY, "mJ", 0.0, 10.0, "FEL pulse energy (gas detector)"),
    ("sigma_x_und", "um", 0.0, 1e5, "rms beam size x at the undulator entrance"),
    ("sigma_y_und", "um", 0.0, 1e5, "rms beam size y at the undulator entrance"),
    ("bmag_x_und", "", 1.0, 1e12, "mismatch Bmag x against the undulator's matched Twiss"),
    ("bmag_y_und", "", 1.0, 1e12, "mismatch Bmag y against the undulator's matched Twiss"),
    ("gain_length", "m", 0.0, 1e15, "3D power gain length (Ming Xie)"),
    ("saturation_length", "m", 0.0, 1e16, "saturation length (Ming Xie); 0 where the beam cannot amplify"),
    ("saturation_power", "GW", 0.0, 1e3, "saturation power (Ming Xie)"),
    ("transmission", "", 0.0, 1.0, "fraction of the charge inside every aperture"),
)
OUTPUT_NAMES = tuple(spec[0] for spec in OUTPUT_SPECS)


def output_channels(defaults: Mapping[str, float]) -> tuple[Channel, ...]:
    return tuple(Channel(name=n, unit=u, low=lo, high=hi, default=float(defaults[n]), description=d)
                 for n, u, lo, hi, d in OUTPUT_SPECS)
