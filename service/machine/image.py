"""Beam sizes from a screen image: an NTNDArray (areaDetector over PV Access) reduced by its moments.

A run names one moment of an image PV as a channel, the reduction's settings after ``?``::

    pva://OTRS:IN20:571:Image:ArrayData#sigma_x
    pva://OTRS:IN20:571:Image:ArrayData?background=12&threshold=0.05&pixel_size=8.5#sigma_x

- ``background``: counts subtracted from every pixel (the camera's dark level; default 0);
- ``threshold``: after that, pixels below this fraction of the peak count as 0 (default 0), which keeps
  the noise of a large dark area out of the second moments;
- ``pixel_size``: the objective's unit per pixel, e.g. µm (default 1: pixels).

Moments: ``x``, ``y`` (the centroid), ``sigma_x``, ``sigma_y`` (the rms sizes about it) and ``total``
(the summed counts left). An image with nothing left (no beam on the screen) has no moments: its
reading is INVALID, discarded and retried like any unusable sample. The channels of one image, with
the same settings, are reduced from one get.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from urllib.parse import parse_qsl

import numpy as np

from service.errors import ConfigError

MOMENTS = ("x", "y", "sigma_x", "sigma_y", "total")
SETTINGS = ("background", "threshold", "pixel_size")


class ImageNameError(ConfigError):
    """A channel name whose image moment or settings cannot be read; the message says which."""


@dataclass(frozen=True)
class ImageMoment:
    """One moment of one image PV, with the reduction's settings."""

    pv: str
    moment: str
    background: float = 0.0
    threshold: float = 0.0
    pixel_size: float = 1.0

    @property
    def reduction(self) -> tuple[str, float, float, float]:
        """What the moments of one get share: the PV and the settings."""
        return self.pv, self.background, self.threshold, self.pixel_size


def is_image(name: str) -> bool:
    """Whether a channel name names an image moment (``…#moment``)."""
    return "#" in name


@functools.cache  # a machine reads the same few names at every shot
def parse(name: str) -> ImageMoment:
    """The image moment a channel name (without its protocol) names; ImageNameError if it names none."""
    head, _, moment = name.partition("#")
    pv, _, query = head.partition("?")
    if moment not in MOMENTS:
        raise ImageNameError(f"{name}: image moment {moment!r}: choose one of {', '.join(MOMENTS)}")
    try:
        pairs = parse_qsl(query, keep_blank_values=True, strict_parsing=bool(query))
    except ValueError:
        raise ImageNameError(f"{name}: image settings are KEY=VALUE pairs joined by &") from None
    settings: dict[str, float] = {}
    for key, text in pairs:
        if key not in SETTINGS:
            raise ImageNameError(f"{name}: image setting {key!r}: choose from {', '.join(SETTINGS)}")
        try:
            settings[key] = float(text)
        except ValueError:
            raise ImageNameError(f"{name}: image setting {key}={text!r} is not a number") from None
    if not pv:
        raise ImageNameError(f"{name}: no image PV before the moment")
    if not 0.0 <= settings.get("threshold", 0.0) < 1.0:
        raise ImageNameError(f"{name}: threshold is a fraction of the peak in [0, 1)")
    if not settings.get("pixel_size", 1.0) > 0.0:
        raise ImageNameError(f"{name}: pixel_size must be positive")
    return ImageMoment(pv, moment, **settings)


def moments(image: np.ndarray, background: float = 0.0, threshold: float = 0.0,
            pixel_size: float = 1.0) -> dict[str, float]:
    """The moments of a 2-D image `[rows (y), columns (x)]`: centroid and rms sizes in pixel_size units
    (from the first pixel's centre), the total in counts; NaN for each when nothing is left."""
    counts = np.clip(np.asarray(image, dtype=np.float64) - background, 0.0, None)
    peak = counts.max(initial=0.0)
    counts[counts < threshold * peak] = 0.0
    total = float(counts.sum())
    if not total > 0.0:
        return dict.fromkeys(MOMENTS, math.nan)
    profile_x, profile_y = counts.sum(axis=0), counts.sum(axis=1)
    x, y = np.arange(profile_x.size), np.arange(profile_y.size)
    cx, cy = float(profile_x @ x) / total, float(profile_y @ y) / total
    sx = math.sqrt(float(profile_x @ (x - cx) ** 2) / total)
    sy = math.sqrt(float(profile_y @ (y - cy) ** 2) / total)
    return {"x": cx * pixel_size, "y": cy * pixel_size, "sigma_x": sx * pixel_size, "sigma_y": sy * pixel_size,
            "total": total}
