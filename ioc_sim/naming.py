"""Which PVs serve a model input, following SLAC's naming.

- ``…:BCTRL`` (magnet setpoint) → readback ``…:BACT`` and trim status ``…:STATCTRLSUB.T``
  (non-zero while the magnet trims);
- ``…_PDES`` / ``…_ADES`` (RF phase / amplitude setpoint) → readback ``…_S_PV`` / ``…_S_AV``
  (the "slow" phase and amplitude averages that LCLS tools read);
- any other name → readback ``<name>_RBV`` (the areaDetector/motor convention), so another lab's
  model with its own names still gets a setpoint/readback pair;
- inputs that the machine only measures (``read_only_inputs``: the LCLS laser and charge) are a
  single read-only PV under their own name.

A fixed input (low == high, e.g. the RF amplitudes of the LCLS study) keeps its setpoint/readback
pair, but the setpoint is read-only.
"""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

from models.base import Channel

_READBACK_SUFFIX = {":BCTRL": ":BACT", "_PDES": "_S_PV", "_ADES": "_S_AV"}


@dataclass(frozen=True)
class InputPVs:
    """The PV names (without the IOC prefix) of one model input."""

    channel: Channel
    setpoint: str  # the channel's own name; a read-only monitor when ``readback`` is None
    readback: str | None
    trim: str | None
    writable: bool


def input_pvs(channel: Channel, read_only_inputs: Collection[str] = ()) -> InputPVs:
    name = channel.name
    if name in read_only_inputs:
        return InputPVs(channel, name, None, None, writable=False)
    readback, trim = f"{name}_RBV", None
    for suffix, readback_suffix in _READBACK_SUFFIX.items():
        if name.endswith(suffix):
            readback = name[: -len(suffix)] + readback_suffix
            break
    if name.endswith(":BCTRL"):
        trim = name[: -len(":BCTRL")] + ":STATCTRLSUB.T"
    return InputPVs(channel, name, readback, trim, writable=not channel.fixed)
