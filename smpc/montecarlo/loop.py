"""The plain per-run closed loop (the reference runner) and the per-process build cache.

One run, steps ``k = 0..K-1`` (discrete time, ``t_k = k Ts``)::

    y_k     = C x_k + v_k                        (or plant.measure() + v_k for a continuous plant)
    xin_k   = estimator(y_k, u_{k-1})            | x_k (true_state) | y_k (measurement)
    u_k     = controller.step(xin_k, ref).u      non-finite -> u_{k-1} held (u_{-1} = 0)
    x_{k+1} = A x_k + B u_k + F w_k              (or plant.advance(u_k, w_k, Ts))

A run that raises is recorded (``failed``, the exception text, the step) with
NaN in the steps it did not reach; the study goes on.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from smpc.controllers import SolverStatus
from smpc.errors import ValidationError
from smpc.guard import PASS_THROUGH, describe_exception
from smpc.montecarlo.builtins import build_estimator
from smpc.montecarlo.config import Study
from smpc.montecarlo.noise import RunInputs
from smpc.montecarlo.registry import PlantModel, load_object

__all__ = ["STATUS_NAMES", "ClosedLoop", "RunRecord", "build_plant", "build_closed_loop", "simulate_run",
           "cached_closed_loop", "run_seed"]

#: Step status codes stored in the results (index into this tuple); ``failed`` marks steps a failed run did not reach.
STATUS_NAMES: tuple[str, ...] = tuple(s.value for s in SolverStatus) + ("failed",)
_STATUS_CODE = {s: i for i, s in enumerate(SolverStatus)}
FAILED_CODE = len(STATUS_NAMES) - 1


def run_seed(seed: int, index: int) -> np.random.SeedSequence:
    """Child ``index`` of ``SeedSequence(seed).spawn(n)`` for any ``n > index`` (built directly)."""
    return np.random.SeedSequence(seed, spawn_key=(index,))


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """Everything one controller's runs need, built once per process.

    Attributes
    ----------
    name : str
        Controller label.
    model : PlantModel
    controller : Controller
    estimator : KalmanFilter or None
    feedback : {"estimate", "true_state", "measurement"}
    reference : (n,) array or None
    """

    name: str
    model: PlantModel
    controller: Any
    estimator: Any
    feedback: str
    reference: NDArray[np.float64] | None


@dataclass(frozen=True, eq=False)
class RunRecord:
    """One finished (or failed) run.

    Attributes
    ----------
    index : int
    x : (K+1, n) array
        Plant states ``x_0..x_K``.
    u : (K, m) array
        Applied inputs.
    x_hat : (K, n_in) array
        What the controller received.
    y : (K, p) array
        Measurements.
    y_true : (K+1, p) array
        Noise-free outputs ``C x_k`` (``plant.outputs()`` for a continuous plant).
    status : (K,) int8 array
        Index into :data:`STATUS_NAMES`.
    exit_code : (K,) int8 array
        Relaxation exit code 0-6, -1 where the controller reports none.
    solve_time_s : (K,) array
        Wall-clock time of each controller step [s] (not deterministic; kept out of the results file).
    failed : bool
    error : str
        ``"ExceptionType: message (step k)"`` for a failed run, else ``""``.
    solver_errors, retries : (K,) int32 arrays, optional
        Failed solver attempts and fallback retries per step (``info["solver_errors"]``,
        ``info["retries"]`` of the controller's step; zeros where it reports none).
    traceback : str
        The full traceback of a failed run ("" otherwise).
    """

    index: int
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    x_hat: NDArray[np.float64]
    y: NDArray[np.float64]
    y_true: NDArray[np.float64]
    status: NDArray[np.int8]
    exit_code: NDArray[np.int8]
    solve_time_s: NDArray[np.float64]
    failed: bool
    error: str
    solver_errors: NDArray[np.int32] | None = None
    retries: NDArray[np.int32] | None = None
    traceback: str = ""

    def arrays(self) -> dict[str, NDArray[Any]]:
        """The record as named arrays (the per-run store file)."""
        K = self.status.shape[0]
        zeros = np.zeros(K, dtype=np.int32)
        return {"x": self.x, "u": self.u, "x_hat": self.x_hat, "y": self.y, "y_true": self.y_true,
                "status": self.status, "exit_code": self.exit_code, "solve_time_s": self.solve_time_s,
                "failed": np.array(self.failed), "error": np.array(self.error), "index": np.array(self.index),
                "solver_errors": zeros if self.solver_errors is None else np.asarray(self.solver_errors, dtype=np.int32),
                "retries": zeros if self.retries is None else np.asarray(self.retries, dtype=np.int32),
                "traceback": np.array(self.traceback)}

    @classmethod
    def from_arrays(cls, a: Any) -> "RunRecord":
        keys = set(a.files if hasattr(a, "files") else a.keys())  # files stored before these fields lack them
        opt = {k: a[k] for k in ("solver_errors", "retries") if k in keys}
        return cls(int(a["index"]), a["x"], a["u"], a["x_hat"], a["y"], a["y_true"], a["status"], a["exit_code"],
                   a["solve_time_s"], bool(a["failed"]), str(a["error"]), opt.get("solver_errors"), opt.get("retries"),
                   str(a["traceback"]) if "traceback" in keys else "")


def build_plant(study: Study, plant_target: str) -> PlantModel:
    """Call the plant factory and check what it returns against the study."""
    factory = load_object(plant_target, "plant.kind")
    model = factory(study.plant.param_dict(), study)
    if not isinstance(model, PlantModel):
        raise ValidationError("plant.kind", f"the factory {plant_target!r} must return a PlantModel, got {type(model).__name__}")
    sysd = model.system
    if not sysd.is_discrete or abs(float(sysd.Ts) - study.Ts) > 1e-12 * study.Ts:  # type: ignore[arg-type]
        raise ValidationError("Ts", f"the plant's design model has Ts = {sysd.Ts}, the study {study.Ts}")
    return model


def build_closed_loop(study: Study, name: str, model: PlantModel, controller_target: str) -> ClosedLoop:
    """Build one controller (its factory), the study's estimator and the reference."""
    spec = study.controller(name)
    factory = load_object(controller_target, f"controllers.{name}.kind")
    try:
        ctrl = factory(spec.param_dict(), model.system, study)
    except ValidationError as exc:
        raise ValidationError(f"controllers.{name}.{exc.field}", str(exc).split(": ", 1)[1]) from exc
    for attr in ("step", "reset"):
        if not callable(getattr(ctrl, attr, None)):
            raise ValidationError(f"controllers.{name}.kind", f"the factory returned an object without {attr}()")
    est = build_estimator(study, model.system)
    feedback = {"kalman": "estimate", "true_state": "true_state", "measurement": "measurement"}[study.estimator.kind]
    ref = None if study.reference is None else np.array(study.reference, dtype=float)
    return ClosedLoop(name, model, ctrl, est, feedback, ref)


_CACHE: dict[tuple[str, str, str, str], ClosedLoop] = {}


def cached_closed_loop(study: Study, name: str, plant_target: str, controller_target: str) -> ClosedLoop:
    """:func:`build_closed_loop` once per process and study (workers compile their controller once)."""
    key = (study.fingerprint(), name, plant_target, controller_target)
    if key not in _CACHE:
        if len(_CACHE) > 16:
            _CACHE.clear()
        _CACHE[key] = build_closed_loop(study, name, build_plant(study, plant_target), controller_target)
    return _CACHE[key]


def simulate_run(loop: ClosedLoop, inputs: RunInputs, seed: np.random.SeedSequence | None = None) -> RunRecord:
    """Run one closed-loop realisation with the plain Python/numpy loop.

    Parameters
    ----------
    loop : ClosedLoop
    inputs : RunInputs
        ``x0`` (n,), ``w`` (K, q), ``v`` (K, p).
    seed : SeedSequence, optional
        The run's seed (passed to ``controller.begin_run`` and, spawned, to a continuous plant's
        own noise generator).

    Returns
    -------
    RunRecord
    """
    sysd = loop.model.system
    plant = loop.model.plant
    ctrl = loop.controller
    est = loop.estimator
    K = inputs.w.shape[0]
    m = sysd.n_inputs
    p = sysd.n_outputs
    A, B, C, F = np.asarray(sysd.A), np.asarray(sysd.B), np.asarray(sysd.C), np.asarray(sysd.F)
    Ts = float(sysd.Ts)  # type: ignore[arg-type]
    x0 = np.array(inputs.x0, dtype=float)
    n = len(plant.state()) if plant is not None else x0.size
    n_in = {"estimate": sysd.n_states if est is not None else p, "true_state": n, "measurement": p}[loop.feedback]
    X = np.full((K + 1, n), np.nan)
    U = np.full((K, m), np.nan)
    XH = np.full((K, n_in), np.nan)
    Y = np.full((K, p), np.nan)
    YT = np.full((K + 1, p), np.nan)
    status = np.full(K, FAILED_CODE, dtype=np.int8)
    codes = np.full(K, -1, dtype=np.int8)
    st = np.full(K, np.nan)
    errs = np.zeros(K, dtype=np.int32)
    retries = np.zeros(K, dtype=np.int32)
    ref = loop.reference
    k = -1
    try:
        ctrl.reset()
        if est is not None:
            est.reset()
        begin = getattr(ctrl, "begin_run", None)
        if callable(begin):
            begin(inputs.index, seed)
        if plant is not None:
            prng = np.random.default_rng(seed.spawn(1)[0] if seed is not None else inputs.index)
            plant.reset(x0, prng)
            x = plant.state()
        else:
            x = x0
        X[0] = x
        YT[0] = plant.outputs() if plant is not None else C @ x
        u_prev = np.zeros(m)
        for k in range(K):
            y = (plant.measure() if plant is not None else C @ x) + inputs.v[k]
            if loop.feedback == "true_state":
                xin = x
            elif loop.feedback == "measurement" or est is None:
                xin = y
            else:
                xin = est.estimate(y, u_prev)
            t0 = time.perf_counter()
            res = ctrl.step(xin, ref)
            dt = time.perf_counter() - t0
            u = np.asarray(res.u, dtype=float).reshape(-1)
            if u.shape != (m,):
                raise ValidationError("controller", f"step() returned u of shape {u.shape}, the plant has {m} input(s)")
            if not np.all(np.isfinite(u)):
                u = u_prev
            Y[k] = y
            XH[k] = xin
            U[k] = u
            status[k] = _STATUS_CODE.get(res.status, _STATUS_CODE[SolverStatus.ERROR])
            if res.exit_code is not None:
                codes[k] = int(res.exit_code)
            if res.info:
                errs[k] = int(res.info.get("solver_errors", 0))
                retries[k] = int(res.info.get("retries", 0))
            st[k] = res.solve_time_s if res.solve_time_s > 0 else dt
            if plant is not None:
                plant.advance(u, inputs.w[k], Ts)
                x = plant.state()
                YT[k + 1] = plant.outputs()
            else:
                x = A @ x + B @ u + F @ inputs.w[k]
                YT[k + 1] = C @ x
            X[k + 1] = x
            u_prev = u
    except PASS_THROUGH:  # an interrupt stops the study (finished runs are stored); it is no run failure
        raise
    except BaseException as exc:  # noqa: BLE001 - a failing run (a solver panic too) is recorded, never fatal
        last = traceback.extract_tb(exc.__traceback__)[-1]
        err = f"{describe_exception(exc)} (step {max(k, 0)}; {last.filename.rsplit('/', 1)[-1]}:{last.lineno})"
        if k >= 0:
            status[k:] = FAILED_CODE
        return RunRecord(inputs.index, X, U, XH, Y, YT, status, codes, st, True, err, errs, retries,
                         traceback.format_exc())
    return RunRecord(inputs.index, X, U, XH, Y, YT, status, codes, st, False, "", errs, retries)
