"""The injector's physics fit: the defaults are its result and meet the landscape study's figures; the search runs."""

from __future__ import annotations

import math
from dataclasses import fields

import pytest

from models.injector import Gun, InjectorSimulator, Lattice
from models.injector.physics_fit import (
    EMITTANCE_PARAMETERS,
    EMITTANCE_TARGETS,
    PARAMETERS,
    TARGETS,
    figures,
    fit,
    misfit,
    simulator,
    within,
)


def test_the_defaults_lie_in_the_parameters_ranges_and_simulator_sets_each_where_it_lives():
    defaults = {**{f.name: f.default for f in fields(Lattice)}, **{f.name: f.default for f in fields(Gun)}}
    for p in PARAMETERS:
        assert p.low <= defaults[p.name] <= p.high, p.name
    sim = simulator({"solenoid_flat": 0.3, "mte_ev": 0.5})
    assert sim.lattice.solenoid_flat == 0.3 and sim.gun.mte_ev == 0.5
    assert sim.gun.crest_energy_mev == Gun().crest_energy_mev  # the others stay at their defaults
    with pytest.raises(KeyError, match="quad_bore"):
        simulator({"quad_bore": 0.02})


def test_the_default_simulator_meets_every_figure_of_issue_14():
    # 600 samples per box, as the fit's refinement measured them: the 13-box median is the tightest
    # (measured 4.61 mm against 3.63, +27 % of the 30 % allowed; 4.49 on 20,000 samples)
    values = figures(InjectorSimulator(), samples=600)
    assert all(within(values).values()), {k: round(v, 3) for k, v in values.items()}
    assert misfit(values) < 0.05  # measured 0.005


def test_misfit_is_zero_at_the_references_and_grows_outside_the_bands():
    at_reference = {key: reference for key, (reference, _) in TARGETS.items()}
    assert misfit(at_reference) == 0.0
    inside = {**at_reference, "median_11": at_reference["median_11"] * 1.2}
    outside = {**at_reference, "median_11": at_reference["median_11"] * 1.6}
    assert 0 < misfit(inside) < 0.001 < misfit(outside)
    assert within(inside)["median_11"] and not within(outside)["median_11"]
    assert misfit({**at_reference, "sigma_x_um": 0.0}) == math.inf


def test_a_small_fit_runs_its_design_then_refines_from_its_best():
    result = fit(designs=4, design_samples=40, evaluations=4, samples=40, workers=1, progress=False)
    assert len(result.design) == 4 and 1 <= len(result.refinement) <= 4 + len(PARAMETERS) + 1
    for trial in result.design + result.refinement:
        assert all(p.low <= trial.values[p.name] <= p.high for p in PARAMETERS)
    # Nelder–Mead starts at the design's best, and what the fit reports is never worse than that start
    assert result.refinement[0].values == pytest.approx(min(result.design, key=lambda t: t.misfit).values)
    assert result.best.misfit <= result.refinement[0].misfit


def test_the_emittance_fit_adds_the_references_en_and_holds_the_mte_near_its_0_4_ev():
    assert set(EMITTANCE_TARGETS) == set(TARGETS) | {"emit_x_um", "emit_y_um"}
    mte = next(p for p in EMITTANCE_PARAMETERS if p.name == "mte_ev")
    assert (mte.low, mte.high) == (0.3, 0.5)
    # the landscape fit's defaults miss the reference's εn of 0.5–0.6 µm (measured 0.94 / 1.09 µm)
    values = figures(InjectorSimulator(), samples=40)
    assert not any(within(values, EMITTANCE_TARGETS)[key] for key in ("emit_x_um", "emit_y_um"))
    assert misfit(values, EMITTANCE_TARGETS) > misfit(values)
