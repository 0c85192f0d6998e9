"""NN-prior Bayesian optimization: proposes setpoints, knows nothing of EPICS.

    problem = Problem(variables=[Variable(name="Q1", unit="kG", low=-4, high=4, max_travel=0.5)],
                      objective=Objective(name="f", direction="minimize"))
    engine = Engine(problem, prior=my_module, weight=CorrelationAdaptive(w0=0.2))
    engine.observe({"Q1": 0.3}, 1.7)
    x = engine.suggest()          # {"Q1": ...}, within [-4, 4] and 0.5 of 0.3
    engine.state.prior_w          # the prior's weight, its r and MAE, fit status and timings
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

# Where each public name lives. They are imported on first use (PEP 562): configs need the specs
# (choices, policies, problem) without torch and BoTorch, which only the engine itself needs.
_WHERE = {
    **dict.fromkeys(("UCB", "Acquisition", "LogEI"), "service.engine.choices"),
    "OptimizerSettings": "service.engine.acquisition",
    **dict.fromkeys(("Engine", "EngineSettings", "RepeatSettings"), "service.engine.engine"),
    **dict.fromkeys(("ConstraintState", "EngineState"), "service.engine.state"),
    **dict.fromkeys(("FitSettings", "build_gp"), "service.engine.gp"),
    "ObjectivePrior": "service.engine.objective_prior",
    **dict.fromkeys(
        ("CorrelationAdaptive", "FixedWeight", "LearnedWeight", "LinearFlattening", "PriorQuality", "WeightPolicy"),
        "service.engine.policies",
    ),
    **dict.fromkeys(("PriorFunction", "PriorMean"), "service.engine.prior"),
    **dict.fromkeys(("Objective", "Problem", "Variable"), "service.problem"),
}

if TYPE_CHECKING:
    from service.engine.acquisition import OptimizerSettings
    from service.engine.choices import UCB, Acquisition, LogEI
    from service.engine.engine import Engine, EngineSettings, RepeatSettings
    from service.engine.gp import FitSettings, build_gp
    from service.engine.objective_prior import ObjectivePrior
    from service.engine.policies import (
        CorrelationAdaptive,
        FixedWeight,
        LearnedWeight,
        LinearFlattening,
        PriorQuality,
        WeightPolicy,
    )
    from service.engine.prior import PriorFunction, PriorMean
    from service.engine.state import ConstraintState, EngineState
    from service.problem import Objective, Problem, Variable


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'service.engine' has no attribute {name!r}")


__all__ = [
    "UCB",
    "Acquisition",
    "ConstraintState",
    "CorrelationAdaptive",
    "Engine",
    "EngineSettings",
    "EngineState",
    "FitSettings",
    "FixedWeight",
    "LearnedWeight",
    "LinearFlattening",
    "LogEI",
    "Objective",
    "ObjectivePrior",
    "OptimizerSettings",
    "PriorFunction",
    "PriorMean",
    "PriorQuality",
    "Problem",
    "RepeatSettings",
    "Variable",
    "WeightPolicy",
    "build_gp",
]
