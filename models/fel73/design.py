"""The design optics of fel73: how the 73 default quad settings were made, and a check of them.

* FODO quads (L2, L3 from LI27 on) follow a phase-advance rule: 45° per cell, integrated strength
  kL = 4 sin(μ/2) / L_cell, scaled with the beam's momentum at the quad (BCTRL = kL · Bρ in kG).
* The 30 matching quads (IN20, L1, after BC1, around BC2, LI25–LI26, LTU) are fitted by least
  squares, free in sign (the fit sets their polarity), so that the beam enters the L2 FODO, the
  regular L3 FODO (at LI27:201) and the undulator matched (Bmag = 1 against each one's periodic
  Twiss), with β kept below a cap in between and the settings near their starting values.

Run ``python -m models.fel73.design`` to refit and rewrite design.json (the shipped defaults); the
tests check the shipped values are matched.
"""

from __future__ import annotations

import argparse
import json
import math

import torch
from scipy.optimize import OptimizeResult, least_squares

from models.fel73.lattice import DESIGN_FILE, DTYPE, GIRDER, QuadSpec, build_lattice, entrance_beam
from models.fel73.transport import Transport, bmag, quad_plane_map, twiss
from models.fel73.undulator import periodic_twiss, undulator_optics

FODO_PHASE_DEG = 45.0
BETA_CAP = {"IN20": 40.0, "L1": 40.0, "BC1": 40.0, "MATCH1": 60.0, "L2": 80.0, "BC2": 120.0,
            "L3": 150.0, "LTU": 150.0}
# Starting integrated strengths (1/m) of the matching quads, by section, before the fit.
MATCH_START_KL = {"IN20": 0.25, "L1": 0.15, "MATCH1": 0.2, "BC2": 0.06, "LTU": 0.08}
L2_START = "QUAD:LI21:401:BCTRL"
L3_REGULAR_START = "QUAD:LI27:201:BCTRL"


def _cell_length(quad: QuadSpec) -> float:
    """A FODO cell is two quad spacings: every girder in L2 and LI26, every other girder in the rest of L3."""
    if quad.section == "L2" or ":LI26:" in quad.name:
        return 2 * GIRDER
    return 4 * GIRDER


def starting_settings(quads: tuple[QuadSpec, ...], transport: Transport) -> torch.Tensor:
    """BCTRL (kG) of the rule for FODO-like quads, of MATCH_START_KL for the others."""
    values = []
    for quad, rigidity in zip(quads, transport.rigidity.tolist()):
        if quad.section in ("L2", "L3"):
            kl = 4 * math.sin(math.radians(FODO_PHASE_DEG) / 2) / _cell_length(quad)
        else:
            kl = MATCH_START_KL[quad.section]
        values.append(quad.polarity * kl * rigidity * 10.0)
    return torch.tensor(values, dtype=DTYPE)


def _cell_twiss(transport: Transport, settings: torch.Tensor, first: int) -> list[tuple[float, float]]:
    """Periodic (β, α) per plane of the FODO cell that starts at quad ``first``'s entrance."""
    k = transport.k1(settings)
    twiss = []
    for plane, sign in ((0, 1.0), (1, -1.0)):
        m = torch.eye(2, dtype=DTYPE)
        for j in (first, first + 1):
            m = quad_plane_map(sign * k[j], transport.lengths[j]) @ m
            m = transport.blocks[j + 1][plane] @ m
        twiss.append(periodic_twiss(m))
    return twiss


class Targets:
    """Where the design must be matched, and to what."""

    def __init__(self, quads: tuple[QuadSpec, ...], transport: Transport, rule: torch.Tensor):
        names = [q.name for q in quads]
        l2, l3 = names.index(L2_START), names.index(L3_REGULAR_START)
        und = undulator_optics()
        self.points = (l2, l3, len(quads))
        twiss = _cell_twiss(transport, rule, l2), _cell_twiss(transport, rule, l3), list(zip(und.beta0, und.alpha0))
        self.beta0 = torch.tensor([[t[0] for t in tw] for tw in twiss], dtype=DTYPE)  # [3 points, 2 planes]
        self.alpha0 = torch.tensor([[t[1] for t in tw] for tw in twiss], dtype=DTYPE)
        sections = [q.section for q in quads] + ["LTU"]
        self.cap = torch.tensor([BETA_CAP[s] for s in sections], dtype=DTYPE)

    def mismatch_vector(self, along: torch.Tensor, point: int) -> torch.Tensor:
        """``[..., 2 planes, 2]`` at target ``point``: (β − β₀, αβ₀ − α₀β) / √(ββ₀); Bmag = 1 + ½|·|²."""
        _, beta, alpha, _ = twiss(along[..., self.points[point], :, :, :])
        beta0, alpha0 = self.beta0[point], self.alpha0[point]
        norm = (beta * beta0).sqrt()
        return torch.stack([(beta - beta0) / norm, (alpha * beta0 - alpha0 * beta) / norm], dim=-1)

    def mismatch(self, along: torch.Tensor) -> torch.Tensor:
        """Bmag ``[..., 3 points, 2 planes]`` from covariances at every checkpoint ``[..., n + 1, 2, 2, 2]``."""
        return bmag(along[..., list(self.points), :, :, :], self.beta0, self.alpha0)

    def beta_excess(self, along: torch.Tensor) -> torch.Tensor:
        _, beta, _, _ = twiss(along)  # [..., points, 2]: the first points of the line
        return torch.relu(beta / self.cap[: beta.shape[-2], None] - 1)


# The matching problems, solved in order along the line: (target point, sections of the free quads).
STAGES = ((0, ("IN20", "L1", "MATCH1")), (1, ("BC2", "L3")), (2, ("LTU",)))


def _match_stage(transport: Transport, targets: Targets, design: torch.Tensor, point: int, free: torch.Tensor,
                 restarts: int, generator: torch.Generator, good_enough: float) -> OptimizeResult:
    """Least squares on one target's mismatch, β over the caps up to it, and a pull to the start."""
    start = design[free].clone()
    upto = targets.points[point] + 1

    def residuals(v: torch.Tensor) -> torch.Tensor:  # [n, free] -> [n, residuals]
        x = design.expand(v.shape[0], -1).clone()
        x[:, free] = v
        along = transport.along(x, points=upto)
        return torch.cat([targets.mismatch_vector(along, point).flatten(1),
                          3 * targets.beta_excess(along).flatten(1), 0.02 * (v - start) / start.abs()], dim=1)

    def jacobian(v: torch.Tensor) -> torch.Tensor:  # forward differences, all columns in one batch
        step = 1e-7 * v.abs().clamp_min(1.0)
        r = residuals(torch.cat([v[None], v + torch.diag(step)]))
        return ((r[1:] - r[0]) / step[:, None]).T

    best = None
    for trial in range(restarts):
        guess = start
        if trial > 0:  # random magnitude (0.3–3 ×) and sign
            scale = 0.3 + 2.7 * torch.rand(start.shape, generator=generator, dtype=DTYPE)
            sign = torch.where(torch.rand(start.shape, generator=generator) < 0.5, -1.0, 1.0).to(DTYPE)
            guess = start * scale * sign
        result = least_squares(lambda v: residuals(torch.from_numpy(v)[None])[0].numpy(), guess.numpy(),
                               jac=lambda v: jacobian(torch.from_numpy(v)).numpy(), method="lm", max_nfev=300)
        if best is None or result.cost < best.cost:
            best = result
        if best.cost < good_enough:
            break
    return best


def fit_design(restarts: int = 16, seed: int = 0, good_enough: float = 1e-3, verbose: bool = True
               ) -> dict[str, float]:
    """Match stage by stage along the line (STAGES), each from up to ``restarts`` starts, stopping at
    the first whose cost is below ``good_enough``.

    The matching quads are free in sign: the fit sets their polarity, and their ranges keep it.
    """
    elements, sections, quads = build_lattice()
    transport = Transport(elements, sections, quads, entrance_beam())
    design = starting_settings(quads, transport)
    targets = Targets(quads, transport, design)
    generator = torch.Generator().manual_seed(seed)
    for point, stage_sections in STAGES:
        free = torch.tensor([q.role == "match" and q.section in stage_sections for q in quads])
        best = _match_stage(transport, targets, design, point, free, restarts, generator, good_enough)
        design[free] = torch.from_numpy(best.x)
        if verbose:
            along = transport.along(design[None])[0]
            print(f"stage {point}: cost {best.cost:.3e}, Bmag {targets.mismatch(along)[point].tolist()}")
    if verbose:
        along = transport.along(design[None])[0]
        print("Bmag at L2 entry, LI27:201, undulator (x, y):", targets.mismatch(along).tolist())
        print("largest beta excess over the caps:", float(targets.beta_excess(along).max()))
    return {q.name: round(float(v), 4) for q, v in zip(quads, design)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--restarts", type=int, default=16)
    args = parser.parse_args()
    design = fit_design(args.restarts)
    DESIGN_FILE.write_text(json.dumps(design, indent=1) + "\n")
    print(f"wrote {len(design)} settings to {DESIGN_FILE}")


if __name__ == "__main__":
    main()
