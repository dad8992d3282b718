"""Registries of plant and controller kinds: a kind names a factory by its import path.

A study names its plant and each controller by a *kind* (``"lqr"``,
``"flexible_arm"``, ...) or directly by an import path ``"package.module:function"``.
The registries map kinds to import paths (strings, not function objects), so
that a study resolved in one process can be rebuilt in any other (process-pool
workers started with ``spawn``, Dask workers on other machines): the resolved
path travels with the study and the worker imports it.

Factory signatures
------------------
Plant factory::

    factory(params: dict, study: Study) -> PlantModel

Controller factory::

    factory(params: dict, system: LTISystem, study: Study) -> Controller

``params`` is the kind's parameter table from the study (a fresh ``dict``),
``system`` the discrete design model of the plant (``PlantModel.system``). A
controller may additionally implement

* ``begin_run(index: int, seed: numpy.random.SeedSequence) -> None``, called before each run
  (after ``reset()``), e.g. to reseed an internal sampler;
* ``linear_feedback() -> LinearFeedback``: the controller is the fixed law
  ``u = clip(K (x - ref) + u0, u_min, u_max)`` and may run in the JAX batched runner.
  :class:`smpc.lqr.LQRController` is recognised without it.

Shipped kinds (generic, in :mod:`smpc.montecarlo.builtins`): plant ``lti``; controllers
``lqr``, ``mpc``, ``constant``. The arm's plants are registered by
:mod:`experiments.studies` (``flexible_arm``, ``virtual_rig``); the stochastic MPC
controllers register themselves the same way when they exist.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from smpc.errors import ValidationError
from smpc.systems import LTISystem

__all__ = [
    "PlantModel",
    "LinearFeedback",
    "register_plant",
    "register_controller",
    "plant_kinds",
    "controller_kinds",
    "resolve_plant",
    "resolve_controller",
    "load_object",
]


@dataclass(frozen=True, eq=False)
class PlantModel:
    """What a plant factory returns.

    Attributes
    ----------
    system : LTISystem
        Discrete design model at the study's ``Ts`` (``x+ = A x + B u + F w``, ``y = C x``);
        the controllers and the Kalman filter are designed on it.
    plant : smpc.simulation.Plant or None
        ``None``: the plant *is* ``system`` (the loops use its matrices; exact and fast).
        Otherwise a continuous plant (e.g. the virtual rig) advanced over ``Ts`` with ``w``
        held, whose own ``measure()`` is used (the study's measurement noise is added on top).
    info : dict
        Facts recorded in the results (parameter set, number of modes, ...).
    """

    system: LTISystem
    plant: Any = None
    info: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class LinearFeedback:
    """A fixed saturated linear law ``u = clip(K (x - ref) + u0, u_min, u_max)``.

    Attributes
    ----------
    K : (m, n) array
    u0 : (m,) array
    u_min, u_max : (m,) arrays (``-inf`` / ``inf`` for none)
    """

    K: NDArray[np.float64]
    u0: NDArray[np.float64]
    u_min: NDArray[np.float64]
    u_max: NDArray[np.float64]


_PLANTS: dict[str, str] = {"lti": "smpc.montecarlo.builtins:lti_plant"}
_CONTROLLERS: dict[str, str] = {
    "lqr": "smpc.montecarlo.builtins:lqr_controller",
    "mpc": "smpc.montecarlo.builtins:mpc_controller",
    "constant": "smpc.montecarlo.builtins:constant_controller",
}


def _check_target(field_name: str, target: str) -> None:
    if not isinstance(target, str) or ":" not in target or not all(target.split(":", 1)):
        raise ValidationError(field_name, f"expected an import path 'package.module:function', got {target!r}")


def register_plant(kind: str, target: str) -> None:
    """Map a plant kind to ``"module:function"`` (re-registering a kind replaces it)."""
    _check_target("target", target)
    _PLANTS[str(kind)] = target


def register_controller(kind: str, target: str) -> None:
    """Map a controller kind to ``"module:function"`` (re-registering a kind replaces it)."""
    _check_target("target", target)
    _CONTROLLERS[str(kind)] = target


def plant_kinds() -> dict[str, str]:
    """Registered plant kinds -> import paths (a copy)."""
    return dict(_PLANTS)


def controller_kinds() -> dict[str, str]:
    """Registered controller kinds -> import paths (a copy)."""
    return dict(_CONTROLLERS)


def _resolve(field_name: str, kind: str, table: dict[str, str], what: str) -> str:
    if kind in table:
        return table[kind]
    if ":" in kind:
        _check_target(field_name, kind)
        return kind
    raise ValidationError(field_name, f"unknown {what} kind {kind!r} (registered: {', '.join(sorted(table))}; "
                                      "or give 'package.module:function')")


def resolve_plant(kind: str, field_name: str = "plant.kind") -> str:
    """Import path of a plant kind (a ``module:function`` kind is returned as is)."""
    return _resolve(field_name, kind, _PLANTS, "plant")


def resolve_controller(kind: str, field_name: str = "controllers.kind") -> str:
    """Import path of a controller kind (a ``module:function`` kind is returned as is)."""
    return _resolve(field_name, kind, _CONTROLLERS, "controller")


def load_object(target: str, field_name: str = "kind") -> Callable[..., Any]:
    """Import ``"package.module:attr"`` and return the attribute."""
    _check_target(field_name, target)
    mod_name, attr = target.split(":", 1)
    try:
        mod = importlib.import_module(mod_name)
    except ImportError as exc:
        raise ValidationError(field_name, f"cannot import {mod_name!r} for {target!r}: {exc}") from exc
    obj: Any = mod
    for part in attr.split("."):
        try:
            obj = getattr(obj, part)
        except AttributeError as exc:
            raise ValidationError(field_name, f"{mod_name!r} has no attribute {attr!r}") from exc
    if not callable(obj):
        raise ValidationError(field_name, f"{target!r} is not callable")
    return obj
