"""Generic plant and controller factories shipped with the engine (see :mod:`smpc.montecarlo.registry`).

Plant ``lti``
    ``A``, ``B`` (required), ``C`` (default identity), ``F`` (default identity: ``w`` enters every
    state, ``x+ = A x + B u + w``; give ``F = B`` for noise at the inputs, as the arm has it): matrices of a
    *discrete* model at the study's ``Ts``; ``continuous = true`` reads them as a continuous
    model and discretises it exactly (ZOH, ``w`` held over the sample).
Controller ``lqr``
    :class:`smpc.lqr.LQRController`: ``Q``, ``R`` (diagonals, matrices or scalars), optional
    ``u_min``, ``u_max`` (saturation).
Controller ``mpc``
    :class:`smpc.mpc.LinearMPC`: ``Q``, ``R``, ``N``, optional ``Nc``, ``S`` (default ``"lqr"``),
    ``u_min``, ``u_max``, ``state_bounds`` (list of ``{index, lower, upper}`` hard bounds on the
    predicted states), ``constraints_from_study`` (true: the study's state and input
    constraints become hard constraints of the nominal MPC), ``solver``, ``fallback``
    (default ``"shift"``).
Controller ``constant``
    ``u`` (list): the open-loop input ``u_k = u`` (a fixed law, batchable).

The estimator of a study (``kalman`` / ``true_state`` / ``measurement``) is built by
:func:`build_estimator` on the plant's design model.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from numpy.typing import NDArray

from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.kalman import KalmanFilter
from smpc.lqr import LQRController
from smpc.montecarlo.config import Study
from smpc.montecarlo.registry import LinearFeedback, PlantModel
from smpc.systems import LTISystem

__all__ = ["lti_plant", "lqr_controller", "mpc_controller", "constant_controller", "ConstantController",
           "build_estimator", "weight_matrix", "linear_feedback_of"]


def weight_matrix(field_name: str, value: Any, size: int) -> NDArray[np.float64]:
    """A weight/covariance from a scalar (times I), a diagonal (list) or a matrix (list of rows)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(field_name, f"expected a number, a diagonal or a matrix, got {value!r}") from exc
    if arr.ndim == 0:
        return float(arr) * np.eye(size)
    if arr.ndim == 1:
        if arr.size == 1 and size != 1:
            return float(arr[0]) * np.eye(size)
        if arr.size != size:
            raise ValidationError(field_name, f"expected a diagonal of {size} values, got {arr.size}")
        return np.diag(arr)
    if arr.shape != (size, size):
        raise ValidationError(field_name, f"expected a {size} x {size} matrix, got shape {arr.shape}")
    return arr


def _check_params(where: str, params: dict[str, Any], allowed: tuple[str, ...], required: tuple[str, ...] = ()) -> None:
    for k in params:
        if k not in allowed:
            raise ValidationError(f"{where}.{k}", f"unknown parameter (allowed: {', '.join(allowed)})")
    for k in required:
        if k not in params:
            raise ValidationError(f"{where}.{k}", "required parameter is missing")


def lti_plant(params: dict[str, Any], study: Study) -> PlantModel:
    """Plant kind ``lti``: a linear model given by its matrices (module docstring)."""
    _check_params("plant", params, ("A", "B", "C", "F", "continuous"), ("A", "B"))
    A = np.array(params["A"], dtype=float)
    B = np.array(params["B"], dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValidationError("plant.A", f"expected a square matrix, got shape {A.shape}")
    n = A.shape[0]
    if B.ndim == 1:
        B = B.reshape(n, -1)
    C = np.array(params["C"], dtype=float) if "C" in params else np.eye(n)
    F = np.array(params["F"], dtype=float) if "F" in params else np.eye(n)
    if F.ndim == 1:
        F = F.reshape(n, -1)
    try:
        if params.get("continuous", False):
            system = LTISystem(A, B, C, None, F, None).discretize(study.Ts)
        else:
            system = LTISystem(A, B, C, None, F, study.Ts)
    except ValidationError as exc:
        raise ValidationError(f"plant.{exc.field}", str(exc).split(": ", 1)[1]) from exc
    return PlantModel(system, None, {"kind": "lti"})


def lqr_controller(params: dict[str, Any], system: LTISystem, study: Study) -> LQRController:
    """Controller kind ``lqr``."""
    _check_params("params", params, ("Q", "R", "u_min", "u_max"), ("Q", "R"))
    return LQRController(system, weight_matrix("params.Q", params["Q"], system.n_states),
                         weight_matrix("params.R", params["R"], system.n_inputs),
                         u_min=params.get("u_min"), u_max=params.get("u_max"))


def mpc_controller(params: dict[str, Any], system: LTISystem, study: Study) -> Any:
    """Controller kind ``mpc`` (nominal :class:`smpc.mpc.LinearMPC`)."""
    from smpc.mpc import LinearMPC

    _check_params("params", params, ("Q", "R", "N", "Nc", "S", "u_min", "u_max", "state_bounds",
                                     "constraints_from_study", "solver", "fallback"), ("Q", "R", "N"))
    n, m = system.n_states, system.n_inputs
    u_min = params.get("u_min")
    u_max = params.get("u_max")
    rows: list[NDArray[np.float64]] = []
    rhs: list[float] = []

    def bound(index: int, lower: float, upper: float, where: str) -> None:
        if not 0 <= index < n:
            raise ValidationError(f"{where}.index", f"expected 0..{n - 1}, got {index}")
        e = np.zeros(n)
        e[index] = 1.0
        if np.isfinite(upper):
            rows.append(e.copy())
            rhs.append(float(upper))
        if np.isfinite(lower):
            rows.append(-e)
            rhs.append(-float(lower))

    for j, b in enumerate(params.get("state_bounds", [])):
        if not isinstance(b, dict) or "index" not in b:
            raise ValidationError(f"params.state_bounds[{j}]", "expected a table {index, lower, upper}")
        bound(int(b["index"]), float(b.get("lower", -np.inf)), float(b.get("upper", np.inf)), f"params.state_bounds[{j}]")
    if params.get("constraints_from_study", False):
        lo = np.full(m, -np.inf)
        hi = np.full(m, np.inf)
        for c in study.constraints:
            if c.signal == "state":
                bound(c.index, c.lower, c.upper, "constraints")
            elif c.signal == "input":
                lo[c.index] = max(lo[c.index], c.lower)
                hi[c.index] = min(hi[c.index], c.upper)
        if u_min is None and np.any(np.isfinite(lo)):
            u_min = lo
        if u_max is None and np.any(np.isfinite(hi)):
            u_max = hi
    sc = (np.array(rows), np.array(rhs)) if rows else None
    kw: dict[str, Any] = {}
    if "solver" in params:
        kw["solver"] = params["solver"]
    return LinearMPC(system, weight_matrix("params.Q", params["Q"], n), weight_matrix("params.R", params["R"], m),
                     int(params["N"]), Nc=params.get("Nc"), S=params.get("S", "lqr"), u_min=u_min, u_max=u_max,
                     state_constraints=sc, fallback=params.get("fallback", "shift"), **kw)


class ConstantController:
    """The open-loop law ``u_k = u`` (a :class:`smpc.controllers.Controller`)."""

    def __init__(self, u: NDArray[np.float64], Ts: float, n_states: int) -> None:
        self.u = np.array(u, dtype=float).reshape(-1)
        self.Ts = float(Ts)
        self.n_inputs = self.u.size
        self._n = n_states

    def reset(self) -> None:
        """Nothing to forget."""

    def step(self, x: NDArray[np.float64], ref: NDArray[np.float64] | None = None) -> StepResult:
        """Return ``u`` whatever ``x``."""
        t0 = time.perf_counter()
        return StepResult(self.u.copy(), SolverStatus.NOT_APPLICABLE, time.perf_counter() - t0)

    def linear_feedback(self) -> LinearFeedback:
        m = self.n_inputs
        return LinearFeedback(np.zeros((m, self._n)), self.u.copy(), np.full(m, -np.inf), np.full(m, np.inf))


def constant_controller(params: dict[str, Any], system: LTISystem, study: Study) -> ConstantController:
    """Controller kind ``constant``."""
    _check_params("params", params, ("u",))
    u = np.array(params.get("u", np.zeros(system.n_inputs)), dtype=float).reshape(-1)
    if u.shape != (system.n_inputs,):
        raise ValidationError("params.u", f"expected {system.n_inputs} values, got {u.size}")
    return ConstantController(u, system.Ts, system.n_states)  # type: ignore[arg-type]


def linear_feedback_of(controller: Any) -> LinearFeedback | None:
    """The fixed law of a controller when it is one (LQR, ``linear_feedback()``), else ``None``."""
    if isinstance(controller, LQRController):
        m = controller.n_inputs
        return LinearFeedback(np.array(controller.K), np.zeros(m), np.array(controller.u_min), np.array(controller.u_max))
    fn = getattr(controller, "linear_feedback", None)
    if callable(fn):
        lf = fn()
        return lf if isinstance(lf, LinearFeedback) else None
    return None


def build_estimator(study: Study, system: LTISystem) -> KalmanFilter | None:
    """The study's estimator on the design model: a steady-state :class:`~smpc.kalman.KalmanFilter` or ``None``.

    The filter's prior for the first measurement is the initial-state mean (``(low + high) / 2``
    for a uniform initial state).
    """
    spec = study.estimator
    if spec.kind != "kalman":
        return None
    init = study.initial_state
    x0 = np.array(init.mean) if init.mean is not None else 0.5 * (np.array(init.low) + np.array(init.high))
    size_q = system.n_disturbances if spec.process_noise == "disturbance" else system.n_states

    def cov(field_name: str, value: tuple[Any, ...], size: int) -> NDArray[np.float64]:
        v = value[0] if len(value) == 1 and not isinstance(value[0], tuple) else value
        return weight_matrix(field_name, [list(r) for r in v] if isinstance(v, tuple) and v and isinstance(v[0], tuple)
                             else (list(v) if isinstance(v, tuple) else v), size)

    Qn = cov("estimator.Qn", spec.Qn, size_q)  # type: ignore[arg-type]
    Rn = cov("estimator.Rn", spec.Rn, system.n_outputs)  # type: ignore[arg-type]
    try:
        return KalmanFilter(system, Qn, Rn, x0=x0, process_noise=spec.process_noise)  # type: ignore[arg-type]
    except ValidationError as exc:
        raise ValidationError(f"estimator.{exc.field}", str(exc).split(": ", 1)[1]) from exc
