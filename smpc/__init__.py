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
import warnings
from typing import TYPE_CHECKING, Any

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
    "simulate": "smpc.simulation",
    "LinearPlant": "smpc.simulation",
    "SimulationResult": "smpc.simulation",
    "Plant": "smpc.simulation",
    "Estimator": "smpc.simulation",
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

# a literal list, so that tools read it; equal to the two errors and the keys of _LAZY (tested)
__all__ = [
    "SMPCError", "ValidationError", "LTISystem", "zoh_discretize", "augment_integral", "IntegralAugmentation",
    "ChanceConstraint", "TerminalConstraint", "Polytope", "terminal_set", "propagate", "simulate_ensemble",
    "GaussianNoise", "UniformNoise", "RademacherNoise", "cantelli_factor", "tightened_bound", "iss_constants",
    "Controller", "StepResult", "SolverStatus", "ExitCode", "StochasticMPC", "OutputFeedbackSMPC", "SMPCConfig",
    "NominalMPC",
    "TightenedSMPC", "TightenedConfig", "LinearMPC", "LQRController", "dlqr", "terminal_cost", "KalmanFilter",
    "steady_state_kalman", "FallbackP4", "call_guarded", "simulate", "LinearPlant", "SimulationResult",
    "Plant", "Estimator", "Study", "load_study", "study_from_dict", "run_study", "StudyOutcome",
    "register_plant", "register_controller", "PlantModel", "clopper_pearson", "estimate_violation",
    "exit_code_histogram", "diagnose", "GapData", "GapConfig", "GapDiagnosis", "ModelFamily",
    "CandidateLibrary", "localize",
]

if TYPE_CHECKING:  # what type checkers and IDEs see: the same names from the same modules as _LAZY (tested)
    from smpc.constraints import ChanceConstraint, TerminalConstraint
    from smpc.controllers import Controller, SolverStatus, StepResult
    from smpc.gap import CandidateLibrary, GapConfig, GapData, GapDiagnosis, ModelFamily, diagnose, localize
    from smpc.guard import call_guarded
    from smpc.kalman import KalmanFilter, steady_state_kalman
    from smpc.lqr import LQRController, dlqr, terminal_cost
    from smpc.montecarlo import (
        PlantModel,
        Study,
        StudyOutcome,
        clopper_pearson,
        estimate_violation,
        exit_code_histogram,
        load_study,
        register_controller,
        register_plant,
        run_study,
        study_from_dict,
    )
    from smpc.mpc import LinearMPC
    from smpc.nominal import NominalMPC
    from smpc.output_feedback import OutputFeedbackSMPC
    from smpc.propagation import GaussianNoise, RademacherNoise, UniformNoise, propagate, simulate_ensemble
    from smpc.relaxation import ExitCode
    from smpc.sdp.fallback import FallbackP4
    from smpc.sets import Polytope, terminal_set
    from smpc.simulation import Estimator, LinearPlant, Plant, SimulationResult, simulate
    from smpc.stability import iss_constants
    from smpc.stochastic import SMPCConfig, StochasticMPC
    from smpc.systems import IntegralAugmentation, LTISystem, augment_integral, zoh_discretize
    from smpc.tightened import TightenedConfig, TightenedSMPC
    from smpc.tightening import cantelli_factor, tightened_bound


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


class _MovedModule(types.ModuleType):
    """The old module path ``smpc.simulate``, kept importable: the module is now ``smpc.simulation``.

    ``smpc.simulate`` is the public function; its module was renamed so that the package
    attribute and the submodule no longer share a name. ``from smpc.simulate import LinearPlant``
    (documented before the rename) still works through this alias in ``sys.modules``, with a
    ``DeprecationWarning``; it loads nothing until a name is asked for, and the import system never
    binds it on the package (it is found in ``sys.modules``, not loaded), so ``smpc.simulate`` stays
    the function.
    """

    def __init__(self, name: str, target: str) -> None:
        super().__init__(name, f"Deprecated alias of {target}.")
        self._target = target

    def __getattr__(self, attr: str) -> Any:
        if attr.startswith("__"):
            raise AttributeError(attr)
        warnings.warn(f"the module path {self.__name__} is deprecated; import from {self._target}",
                      DeprecationWarning, stacklevel=2)
        return getattr(importlib.import_module(self._target), attr)

    def __dir__(self) -> list[str]:
        return dir(importlib.import_module(self._target))


sys.modules.setdefault("smpc.simulate", _MovedModule("smpc.simulate", "smpc.simulation"))
