"""Beam sizes from a screen image: image moments with a background and a threshold, channel names that
name them, and PvaMachine reducing an NTNDArray served by a real p4p server over loopback."""

from __future__ import annotations

import math
import os
import time

import numpy as np
import pytest

from service.ca_server import free_port
from service.machine import Severity
from service.machine.image import ImageMoment, ImageNameError, moments, parse

p4p = pytest.importorskip("p4p")


def spot(nx: int = 80, ny: int = 60, cx: float = 41.5, cy: float = 27.0, sx: float = 6.0, sy: float = 3.5,
         peak: float = 1000.0, background: float = 20.0, noise: float = 3.0, seed: int = 0) -> np.ndarray:
    """A Gaussian beam spot on a camera's dark level with read noise, as a 12-bit camera gives it."""
    y, x = np.mgrid[0:ny, 0:nx]
    image = background + peak * np.exp(-0.5 * (((x - cx) / sx) ** 2 + ((y - cy) / sy) ** 2))
    image += np.random.default_rng(seed).normal(0.0, noise, image.shape)
    return np.clip(np.round(image), 0, 4095).astype(np.uint16)


def test_moments_recover_the_spot_once_the_dark_level_and_the_noise_are_cut():
    m = moments(spot(), background=20.0, threshold=0.01, pixel_size=8.5)
    assert m["x"] == pytest.approx(41.5 * 8.5, rel=2e-3) and m["y"] == pytest.approx(27.0 * 8.5, rel=2e-3)
    # the threshold cuts the Gaussian's far tails too: at 1 % of the peak the sizes came out 1.5–2.1 % small
    # (3 noise seeds; 4 % at 2 %, 8 % at 5 %)
    assert m["sigma_x"] == pytest.approx(6.0 * 8.5, rel=0.03) and m["sigma_y"] == pytest.approx(3.5 * 8.5, rel=0.03)
    raw = moments(spot())  # the dark level left in: every pixel counts, the sizes are far too large
    assert raw["sigma_x"] > 2 * 6.0 and raw["sigma_y"] > 2 * 3.5


def test_an_empty_screen_has_no_moments():
    assert all(math.isnan(v) for v in moments(np.full((10, 10), 20), background=20.0).values())


@pytest.mark.parametrize("name, expected", [
    ("CAM:IMG#sigma_x", ImageMoment("CAM:IMG", "sigma_x")),
    ("CAM:IMG?background=12&threshold=0.05&pixel_size=8.5#total", ImageMoment("CAM:IMG", "total", 12.0, 0.05, 8.5)),
])
def test_a_channel_name_names_an_image_moment(name, expected):
    assert parse(name) == expected


@pytest.mark.parametrize("name, says", [
    ("CAM:IMG#sigma_z", "image moment 'sigma_z'"),
    ("CAM:IMG?bg=3#x", "image setting 'bg'"),
    ("CAM:IMG?threshold=high#x", "threshold='high' is not a number"),
    ("CAM:IMG?threshold=1#x", "threshold is a fraction"),
    ("CAM:IMG?pixel_size=0#x", "pixel_size must be positive"),
    ("#x", "no image PV"),
    ("CAM:IMG?threshold#x", "KEY=VALUE pairs"),
])
def test_a_bad_image_name_is_refused_naming_what(name, says):
    with pytest.raises(ImageNameError, match=says):
        parse(name)


def frame(image: np.ndarray):
    """An NTNDArray of `image`, time-stamped as areaDetector stamps each frame."""
    from p4p.nt import NTNDArray

    return NTNDArray().wrap(image, timestamp=time.time())


@pytest.fixture
def camera():
    """An areaDetector-like NTNDArray PV on a p4p server in this process, on this session's PVA ports."""
    from p4p.server import Server
    from p4p.server.thread import SharedPV

    pv = SharedPV(initial=frame(spot()))
    conf = {k: v for k, v in os.environ.items() if k.startswith("EPICS_PVA")}
    with Server(providers=[{"TEST:CAM:Image": pv}], conf={**conf, "EPICS_PVAS_SERVER_PORT": str(free_port())},
                useenv=False):
        yield pv


def test_pva_machine_reduces_an_ntndarray_to_beam_sizes(camera):
    from service.machine.pva import PvaMachine

    settings = "?background=20&threshold=0.01&pixel_size=8.5"
    names = [f"TEST:CAM:Image{settings}#{m}" for m in ("sigma_x", "sigma_y", "total")]
    machine = PvaMachine(get_timeout=10.0)
    try:
        got = machine.read(names)
        sx, sy, total = (got[n] for n in names)
        assert sx.value == pytest.approx(6.0 * 8.5, rel=0.03) and sy.value == pytest.approx(3.5 * 8.5, rel=0.03)
        assert total.value > 1000 and sx.usable and sx.timestamp > 0
        measured = machine.measure_objective(_expression(), {"sx": names[0], "sy": names[1]}, shots=2)
        assert measured.objective == pytest.approx(math.hypot(6.0 * 8.5, 3.5 * 8.5), rel=0.03)
        camera.post(frame(np.full((60, 80), 20, dtype=np.uint16)))  # the beam gone from the screen
        empty = machine.read(names[:1])[names[0]]
        assert math.isnan(empty.value) and empty.severity == Severity.INVALID and not empty.usable
    finally:
        machine.close()


def _expression():
    from service.expression import Expression

    return Expression("sqrt(sx**2 + sy**2)", ["sx", "sy"])
