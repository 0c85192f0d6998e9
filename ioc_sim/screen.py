"""A simulated screen camera over PV Access: a Gaussian beam spot at the machine's beam sizes, served as
an NTNDArray (areaDetector's form), so that image objectives can be tried without a camera.

``heron sim-ioc --protocols ca,pva --screen NAME=SIZE_X,SIZE_Y`` serves NAME as frames of SHAPE
pixels of ``--screen-pixel`` (the sizes' unit per pixel), the spot centred with the rms sizes the two
output PVs show, on a dark level of DARK counts with Gaussian read noise, as a 12-bit camera gives
them; a new frame each time the sizes change. A spot larger than the screen is cut at its edges, as on
a real one.
"""

from __future__ import annotations

import asyncio
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from p4p.nt import NTNDArray
from p4p.server.thread import SharedPV

from service.pva_mirror import PvaMirror

SHAPE = (256, 256)  # rows (y), columns (x)
DARK, READ_NOISE, PEAK = 20.0, 2.0, 3000.0  # counts


def parse_screen(text: str) -> tuple[str, tuple[str, str]]:
    """NAME=SIZE_X,SIZE_Y → (NAME, (SIZE_X, SIZE_Y)); ValueError naming the form otherwise."""
    name, _, sizes = text.partition("=")
    parts = sizes.split(",")
    if not name or len(parts) != 2 or not all(parts):
        raise ValueError(f"--screen {text!r}: expected NAME=SIZE_X_PV,SIZE_Y_PV")
    return name, (parts[0], parts[1])


def frame(sigma_x: float, sigma_y: float, rng: np.random.Generator) -> np.ndarray:
    """One camera frame `[rows, columns]` (uint16) of a centred Gaussian spot of rms sizes in pixels."""
    rows, columns = SHAPE
    y, x = np.ogrid[0:rows, 0:columns]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        spot = PEAK * np.exp(-0.5 * (((x - columns / 2) / sigma_x) ** 2 + ((y - rows / 2) / sigma_y) ** 2))
    image = DARK + np.nan_to_num(spot) + rng.normal(0.0, READ_NOISE, SHAPE)
    return np.clip(np.round(image), 0, 4095).astype(np.uint16)


class ScreenMirror(PvaMirror):
    """The IOC's PVs over PV Access (service.pva_mirror), and a screen camera per `screens` entry: image
    PV name → the PVs of its rms sizes x and y, `pixel` size units per pixel."""

    def __init__(self, pvdb: Mapping[str, Any], loop: asyncio.AbstractEventLoop, interfaces: Sequence[str],
                 screens: Mapping[str, tuple[str, str]], pixel: float, seed: int = 0):
        self._pvdb, self._pixel, self._rng = pvdb, pixel, np.random.default_rng(seed)
        self._shown = {name: self._sizes(pvs) for name, pvs in screens.items()}  # the sizes each frame shows
        self._screens = {name: (SharedPV(initial=self._frame(pvs, self._shown[name])), pvs)
                         for name, pvs in screens.items()}
        super().__init__(pvdb, loop, interfaces, extra={name: pv for name, (pv, _) in self._screens.items()})

    def _sizes(self, pvs: tuple[str, str]) -> tuple[float, float]:
        return float(self._pvdb[pvs[0]].value), float(self._pvdb[pvs[1]].value)

    def _frame(self, pvs: tuple[str, str], sizes: tuple[float, float]) -> Any:
        pixels = frame(sizes[0] / self._pixel, sizes[1] / self._pixel, self._rng)
        return NTNDArray().wrap(pixels, timestamp=self._pvdb[pvs[0]].timestamp)

    def sync(self) -> None:
        """Post what changed: the mirrored PVs, and a new frame of each screen whose sizes changed."""
        super().sync()
        for name, (pv, pvs) in self._screens.items():
            sizes = self._sizes(pvs)
            if sizes != self._shown[name]:
                self._shown[name] = sizes
                pv.post(self._frame(pvs, sizes))
