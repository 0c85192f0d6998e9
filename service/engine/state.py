"""Where an engine stands, as plain data: what the daemon reads from an engine in this process or in
its worker, without importing torch or BoTorch."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class ConstraintState(BaseModel):
    """A constraint model after the latest observe() / suggest()."""

    model_config = ConfigDict(frozen=True)

    name: str
    below: float | None
    above: float | None
    n_violations: int  # observations on which it did not hold
    last: float | None  # the latest observed value
    prior_r: float | None
    prior_mae: float | None
    prior_w: float
    fit_ok: bool
    fit_message: str


class EngineState(BaseModel):
    """Where the engine stands after the latest observe() / suggest()."""

    step: int  # the policy step: observations so far, initial points included (see policies.py)
    n_observations: int
    prior_r: float | None  # Pearson r of prior predictions vs observations; None until defined
    prior_mae: float | None  # mean |y - m(x)|, objective units
    prior_w: float  # weight of the prior in the next suggestion; 0 without a prior
    fit_ok: bool  # False if the latest hyperparameter fit failed (fit_message says what was kept)
    fit_message: str
    fit_s: float  # seconds of the latest fit (fit_ahead()'s too, which ran outside suggest())
    fitted_on: int = 0  # evaluations the hyperparameters were fitted on (see EngineSettings.lagged_fit_*)
    acq_s: float  # seconds of the latest acquisition optimization (prior seeding included)
    best_x: dict[str, float] | None  # the best feasible observation (every constraint held)
    best_y: float | None
    n_feasible: int = 0  # observations on which every constraint held (all of them without constraints)
    constraints: list[ConstraintState] = []  # per constraint: its model's r, MAE, w, fit and violations
