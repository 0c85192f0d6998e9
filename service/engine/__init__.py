"""NN-prior Bayesian optimization: proposes setpoints, knows nothing of EPICS."""

from service.engine.acquisition import Acquisition, ExpectedImprovement, OptimizerSettings, UpperConfidenceBound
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
from service.engine.problem import Objective, Problem, Variable

__all__ = [
    "Acquisition",
    "CorrelationAdaptive",
    "Engine",
    "EngineSettings",
    "EngineState",
    "ExpectedImprovement",
    "FitSettings",
    "FixedWeight",
    "LinearFlattening",
    "Objective",
    "ObjectivePrior",
    "OptimizerSettings",
    "PriorFunction",
    "PriorMean",
    "PriorQuality",
    "Problem",
    "UpperConfidenceBound",
    "Variable",
    "WeightPolicy",
    "build_gp",
]
