"""smpc: generic chance-constrained (stochastic) linear model predictive control.

This package knows nothing about any particular plant (see ``ARCHITECTURE.md``).
The names in ``__all__`` are its **stable public API**: what a user builds with,
importable as ``from smpc import StochasticMPC``. They keep their names and
signatures across minor versions; everything else stays in its module
(``smpc.sdp.p4``, ``smpc.montecarlo.engine``, ...) and may change.

Importing ``smpc`` is cheap: each public name is resolved on first use
(module ``__getattr__``, PEP 562), so ``import smpc`` does not pull in cvxpy,
JAX or scipy until a controller, the Monte Carlo engine or the gap diagnosis
is asked for.

Groups (the documentation's API reference follows them):

- errors: :class:`SMPCError`, :class:`ValidationError`
- systems: :class:`LTISystem`, :func:`zoh_discretize`, :func:`augment_integral`,
  :class:`IntegralAugmentation`
- constraints: :class:`ChanceConstraint`, :class:`TerminalConstraint`, :class:`Polytope`,
  :func:`terminal_set`
- propagation and tightening: :func:`propagate`, :func:`simulate_ensemble`,
  :class:`GaussianNoise`, :class:`UniformNoise`, :class:`RademacherNoise`,
  :func:`cantelli_factor`, :func:`tightened_bound`, :func:`iss_constants`
- controllers: :class:`Controller`, :class:`StepResult`, :class:`SolverStatus`,
  :class:`ExitCode`, :class:`StochasticMPC`, :class:`OutputFeedbackSMPC`, :class:`SMPCConfig`,
  :class:`NominalMPC`, :class:`TightenedSMPC`, :class:`TightenedConfig`, :class:`LinearMPC`,
  :class:`LQRController`, :func:`dlqr`, :func:`terminal_cost`, :class:`KalmanFilter`,
  :func:`steady_state_kalman`
- the solver boundary: :class:`FallbackP4` (a P4 level whose solver failed is retried along a
  chain, never read as infeasible), :func:`call_guarded` (any third-party call: a panic is a status)
- simulation: :func:`simulate`, :class:`LinearPlant`, :class:`SimulationResult`,
  :class:`Plant`, :class:`Estimator`
- Monte Carlo: :class:`Study`, :func:`load_study`, :func:`study_from_dict`,
  :func:`run_study`, :class:`StudyOutcome`, :func:`register_plant`,
  :func:`register_controller`, :class:`PlantModel`, :func:`clopper_pearson`,
  :func:`estimate_violation`, :func:`exit_code_histogram`
- gap diagnosis: :func:`diagnose`, :class:`GapData`, :class:`GapConfig`,
  :class:`GapDiagnosis`, :class:`ModelFamily`, :class:`CandidateLibrary`,
  :func:`localize`
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import Any

from smpc.errors import SMPCError, ValidationError

__version__ = "0.1.0"

# public name -> the module that defines it (resolved lazily by __getattr__)
_LAZY: dict[str, str] = {
    # systems
    "LTISystem": "smpc.systems",
    "zoh_discretize": "smpc.systems",
    "augment_integral": "smpc.systems",
    "IntegralAugmentation": "smpc.systems",
    # constraints and sets
    "ChanceConstraint": "smpc.constraints",
    "TerminalConstraint": "smpc.constraints",
    "Polytope": "smpc.sets",
    "terminal_set": "smpc.sets",
    # propagation, tightening, stability
    "propagate": "smpc.propagation",
    "simulate_ensemble": "smpc.propagation",
    "GaussianNoise": "smpc.propagation",
    "UniformNoise": "smpc.propagation",
    "RademacherNoise": "smpc.propagation",
    "cantelli_factor": "smpc.tightening",
    "tightened_bound": "smpc.tightening",
    "iss_constants": "smpc.stability",
    # controllers
    "Controller": "smpc.controllers",
    "StepResult": "smpc.controllers",
    "SolverStatus": "smpc.controllers",
    "ExitCode": "smpc.relaxation",
    "StochasticMPC": "smpc.stochastic",
    "OutputFeedbackSMPC": "smpc.output_feedback",
    "SMPCConfig": "smpc.stochastic",
    "NominalMPC": "smpc.nominal",
    "TightenedSMPC": "smpc.tightened",
    "TightenedConfig": "smpc.tightened",
    "LinearMPC": "smpc.mpc",
    "LQRController": "smpc.lqr",
    "dlqr": "smpc.lqr",
    "terminal_cost": "smpc.lqr",
    "KalmanFilter": "smpc.kalman",
    "steady_state_kalman": "smpc.kalman",
    # the solver boundary
    "FallbackP4": "smpc.sdp.fallback",
    "call_guarded": "smpc.guard",
    # simulation
    "simulate": "smpc.simulate",
    "LinearPlant": "smpc.simulate",
    "SimulationResult": "smpc.simulate",
    "Plant": "smpc.simulate",
    "Estimator": "smpc.simulate",
    # Monte Carlo
    "Study": "smpc.montecarlo",
    "load_study": "smpc.montecarlo",
    "study_from_dict": "smpc.montecarlo",
    "run_study": "smpc.montecarlo",
    "StudyOutcome": "smpc.montecarlo",
    "register_plant": "smpc.montecarlo",
    "register_controller": "smpc.montecarlo",
    "PlantModel": "smpc.montecarlo",
    "clopper_pearson": "smpc.montecarlo",
    "estimate_violation": "smpc.montecarlo",
    "exit_code_histogram": "smpc.montecarlo",
    # gap diagnosis
    "diagnose": "smpc.gap",
    "GapData": "smpc.gap",
    "GapConfig": "smpc.gap",
    "GapDiagnosis": "smpc.gap",
    "ModelFamily": "smpc.gap",
    "CandidateLibrary": "smpc.gap",
    "localize": "smpc.gap",
}

__all__ = ["SMPCError", "ValidationError", *_LAZY]


def __getattr__(name: str) -> Any:
    """Resolve a public name on first use (PEP 562) and cache it in the module."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'smpc' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


class _Package(types.ModuleType):
    """``smpc`` itself, so that ``smpc.simulate`` stays the function.

    Importing the submodule ``smpc.simulate`` (any ``from smpc.simulate import ...``)
    makes the import system bind the module as the package attribute ``simulate``,
    which would shadow the public function depending on import order. This property
    answers the function whatever was imported first; the submodule stays reachable
    as ``sys.modules["smpc.simulate"]`` and through ``from smpc.simulate import ...``.
    """

    @property
    def simulate(self) -> Any:
        return getattr(importlib.import_module("smpc.simulate"), "simulate")

    @simulate.setter
    def simulate(self, value: Any) -> None:
        if not (isinstance(value, types.ModuleType) and value.__name__ == "smpc.simulate"):
            raise AttributeError("smpc.simulate is the public function; patch smpc.simulate.simulate instead")


sys.modules[__name__].__class__ = _Package
