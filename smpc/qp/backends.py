"""The registry of QP solver backends: each solver in its own module behind :class:`QPBackend`.

The interface (the QP form, the multipliers' sign convention, the status maps, the tolerances) is
:mod:`smpc.qp.interface`; each solver package is wrapped by one small module
(:mod:`smpc.qp.piqp_backend`, :mod:`smpc.qp.clarabel_backend`, :mod:`smpc.qp.osqp_backend`,
:mod:`smpc.qp.daqp_backend`), as cvxpy keeps one interface module per solver. This module holds the
table that names them (:func:`register_backend` adds a user's own) and :func:`get_backend`. Every
name is also importable from here, as before the split.

Backends
--------
``"piqp"`` (default)
    PIQP dense interface (``piqp.DenseSolver``, proximal interior point);
    ``warm_start`` is ignored (interior-point method).
``"clarabel"``
    Clarabel's Python API (``clarabel.DefaultSolver``), presolve disabled so
    that data updates are allowed; ``warm_start`` ignored.
``"osqp"``
    OSQP (ADMM; the optional ``qp`` extra) with polishing; uses ``warm_start`` (primal only). Its
    solve runs with Python's ``sys.stdout`` redirected unless ``verbose``
    (OSQP 1.x prints a polishing notice otherwise), so it is not thread-safe.
``"daqp"``
    DAQP (dual active set, ``daqp.Model``; a core dependency, like PIQP and
    Clarabel); ``warm_start`` ignored (DAQP keeps its own working set).

``settings`` passed to :func:`get_backend` are the solver's own option names
(``eps_abs`` for PIQP, ``tol_gap_abs`` for Clarabel, ...).

``settings`` passed to :func:`get_backend` are the solver's own option names
(``eps_abs`` for PIQP, ``tol_gap_abs`` for Clarabel, ...).
"""

from __future__ import annotations

from typing import Any

from smpc.errors import ValidationError
from smpc.qp.clarabel_backend import ClarabelBackend
from smpc.qp.daqp_backend import DAQPBackend
from smpc.qp.interface import BackendUnavailableError, QPBackend, QPData, QPSolution, RawResult
from smpc.qp.osqp_backend import OSQPBackend
from smpc.qp.piqp_backend import PIQPBackend

__all__ = [
    "DEFAULT_BACKEND",
    "BackendUnavailableError",
    "QPSolution",
    "QPBackend",
    "QPData",
    "RawResult",
    "PIQPBackend",
    "ClarabelBackend",
    "OSQPBackend",
    "DAQPBackend",
    "register_backend",
    "known_backends",
    "available_backends",
    "get_backend",
]

DEFAULT_BACKEND = "piqp"


_REGISTRY: dict[str, type[QPBackend]] = {}


def register_backend(cls: type[QPBackend]) -> type[QPBackend]:
    """Class decorator adding a :class:`QPBackend` subclass to the registry under ``cls.name``."""
    if not (isinstance(cls, type) and issubclass(cls, QPBackend)) or not cls.name:
        raise ValidationError("cls", "expected a QPBackend subclass with a non-empty name")
    _REGISTRY[cls.name] = cls
    return cls


def known_backends() -> tuple[str, ...]:
    """Names of every registered backend, installed or not."""
    return tuple(_REGISTRY)


def available_backends() -> tuple[str, ...]:
    """Names of the registered backends whose package imports (the default first)."""
    names = [n for n, c in _REGISTRY.items() if c.is_available()]
    return tuple(sorted(names, key=lambda n: n != DEFAULT_BACKEND))


def get_backend(name: str = DEFAULT_BACKEND, **settings: Any) -> QPBackend:
    """A fresh backend object.

    Parameters
    ----------
    name : str
        One of :func:`known_backends` (``"piqp"``, ``"clarabel"``, ``"osqp"``, ``"daqp"``).
    **settings
        Solver options in the solver's own names.

    Raises
    ------
    ValidationError
        ``field == "solver"``: unknown name (the message lists the known ones).
    BackendUnavailableError
        ``field == "solver"``: known but not installed (the message says how to install it).
    """
    if not isinstance(name, str) or name.lower() not in _REGISTRY:
        raise ValidationError("solver", f"unknown QP backend {name!r}; choose one of {sorted(_REGISTRY)} "
                                        f"(installed: {list(available_backends())})")
    cls = _REGISTRY[name.lower()]
    if not cls.is_available():
        raise BackendUnavailableError("solver", f"QP backend {cls.name!r} is not installed ({cls.install_hint}); "
                                                f"installed: {list(available_backends())}")
    return cls(**settings)


for _cls in (PIQPBackend, ClarabelBackend, OSQPBackend, DAQPBackend):  # the built-in table, in this order
    register_backend(_cls)
