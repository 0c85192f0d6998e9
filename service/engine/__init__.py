"""NN-prior Bayesian optimization: proposes setpoints, knows nothing of EPICS.

    problem = Problem(variables=[Variable(name="Q1", unit="kG", low=-4, high=4, max_travel=0.5)],
                      objective=Objective(name="f", direction="minimize"))
    engine = Engine(problem, prior=my_module, weight=CorrelationAdaptive(w0=0.2))
    engine.observe({"Q1": 0.3}, 1.7)
    x = engine.suggest()          # {"Q1": ...}, within [-4, 4] and 0.5 of 0.3
    engine.state.prior_w          # the prior's weight, its r and MAE, fit status and timings
"""

from service.engine.acquisition import UCB, Acquisition, LogEI, OptimizerSettings
from service.engine.engine import Engine, EngineSettings, EngineState
from service.engine.gp import FitSettings, build_gp
from service.engine.objective_prior import ObjectivePrior
from service.engine.policies import (
    CorrelationAdaptive,
    FixedWeight,
    LinearFlattening,
    PriorQuality,
    WeightPolicy,
)
from service.engine.prior import PriorFunction, PriorMean
from service.problem import Objective, Problem, Variable

__all__ = [
    "UCB",
    "Acquisition",
    "CorrelationAdaptive",
    "Engine",
    "EngineSettings",
    "EngineState",
    "FitSettings",
    "FixedWeight",
    "LinearFlattening",
    "LogEI",
    "Objective",
    "ObjectivePrior",
    "OptimizerSettings",
    "PriorFunction",
    "PriorMean",
    "PriorQuality",
    "Problem",
    "Variable",
    "WeightPolicy",
    "build_gp",
]
