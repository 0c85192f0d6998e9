"""Quad calibration errors: a fel73 "machine" whose lattice is not the model's.

Each quad's excitation curve is off by its own few per cent: the magnet the machine's quad ``i``
really makes at setting ``x_i`` is the model's at ``(1 + σ z_i) x_i``, with ``z_i`` standard normal
from a seeded generator. As a :class:`~models.mismatch.Mismatch` (``input_scale``) it goes behind
the simulated IOC (``heron sim-ioc --machine fel73 --mismatch FILE``) or into a benchmark world,
while the prior keeps the nominal lattice. Written as YAML by::

    python -m models.fel73.mismatch --sigma 0.03 --seed 73 > calibration_errors.yaml
"""

from __future__ import annotations

import argparse

import torch
import yaml

from models.fel73.channels import FEL73_INPUTS
from models.mismatch import Mismatch

SIGMA = 0.03  # rms relative calibration error per quad: "a few per cent"
SEED = 73


def calibration_errors(sigma: float = SIGMA, seed: int = SEED) -> Mismatch:
    """Per-quad scale errors ``1 + σ z``, ``z ~ N(0, 1)`` drawn from ``seed``, the same on every call."""
    if not 0 <= sigma < 0.5:
        raise ValueError(f"sigma must be in [0, 0.5), got {sigma}")
    z = torch.randn(len(FEL73_INPUTS), generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    return Mismatch(input_scale={c.name: 1.0 + sigma * float(v) for c, v in zip(FEL73_INPUTS, z)})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sigma", type=float, default=SIGMA, help=f"rms relative error (default {SIGMA})")
    parser.add_argument("--seed", type=int, default=SEED, help=f"seed of the errors (default {SEED})")
    args = parser.parse_args(argv)
    print(yaml.safe_dump(calibration_errors(args.sigma, args.seed).model_dump(exclude_defaults=True), sort_keys=False))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
