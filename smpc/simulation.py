"""Sampled-data closed-loop simulation over a generic continuous plant.

The loop, at each sample ``t_k = k Ts``::

    y_k     = plant.measure()                       sensors (noise, quantisation) at t_k
    x_hat_k = estimator.estimate(y_k, u_{k-1})      or y_k itself / the true state
    u_k     = controller.step(x_hat_k, ref_k).u     the controller's answer
    u_k is applied from t_k + computation_delay     zero-order hold, earlier command held until then

and between samples the plant is advanced on a fine grid of ``fine_steps``
points per sample (split exactly at the instants the applied input changes),
recording the true outputs there, so that constraint violations between samples
(thesis Figure 5.15) are visible. The plant integrates itself
(:class:`Plant.advance`): a linear plant exactly (:class:`LinearPlant`), the
virtual rig with its own event-aware integrator.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from tqdm.auto import tqdm

from smpc.controllers import Controller, SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.systems import LTISystem, zoh_discretize
from smpc.validation import positive_int, real_scalar

__all__ = ["Plant", "Estimator", "LinearPlant", "SimulationResult", "simulate"]


@runtime_checkable
class Plant(Protocol):
    """A continuous-time plant that integrates itself between input changes.

    Attributes
    ----------
    n_inputs, n_outputs, n_disturbances : int
        Sizes of ``u``, ``y`` and ``w``.
    output_names : tuple of str
        Names of the outputs (``("theta", "w_tip")`` for the arm).
    """

    n_inputs: int
    n_outputs: int
    n_disturbances: int
    output_names: tuple[str, ...]

    def reset(self, x0: NDArray[np.float64] | None, rng: np.random.Generator) -> None:
        """Set the initial state (``None``: the plant's rest state) and the generator for its noise."""
        ...

    def advance(self, u: NDArray[np.float64], w: NDArray[np.float64], h: float) -> None:
        """Integrate over ``h`` seconds with the input ``u`` and disturbance ``w`` held."""
        ...

    def state(self) -> NDArray[np.float64]:
        """Current physical state (a copy)."""
        ...

    def outputs(self) -> NDArray[np.float64]:
        """True (noise-free) outputs now."""
        ...

    def measure(self) -> NDArray[np.float64]:
        """Outputs as the sensors read them now (may draw noise from the plant's generator)."""
        ...

    def signals(self) -> dict[str, float]:
        """Named internal signals worth logging (e.g. applied and friction torque)."""
        ...


@runtime_checkable
class Estimator(Protocol):
    """A state estimator sampled with the controller (e.g. a Kalman filter)."""

    def reset(self) -> None: ...

    def estimate(self, y: NDArray[np.float64], u_prev: NDArray[np.float64]) -> NDArray[np.float64]:
        """State estimate at the current sample from ``y_k`` and the previous command ``u_{k-1}``."""
        ...


class LinearPlant:
    """A continuous :class:`~smpc.systems.LTISystem` as a :class:`Plant`, integrated exactly.

    Parameters
    ----------
    system : LTISystem
        Continuous-time model; ``y = C x + D u``.
    measurement_noise_std : array_like, optional
        Standard deviation of white Gaussian noise added to each measured output.
    """

    def __init__(self, system: LTISystem, measurement_noise_std: ArrayLike | None = None) -> None:
        if system.is_discrete:
            raise ValidationError("system", "LinearPlant needs a continuous-time model (Ts=None)")
        self.system = system
        self.n_inputs = system.n_inputs
        self.n_outputs = system.n_outputs
        self.n_disturbances = system.n_disturbances
        self.output_names = system.output_names
        std = np.zeros(system.n_outputs) if measurement_noise_std is None else np.asarray(measurement_noise_std, dtype=float)
        if std.shape != (system.n_outputs,) or np.any(std < 0):
            raise ValidationError("measurement_noise_std", f"expected {system.n_outputs} non-negative values")
        self._std = std
        self._cache: dict[float, tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]] = {}
        self._x = np.zeros(system.n_states)
        self._u = np.zeros(system.n_inputs)
        self._rng = np.random.default_rng(0)

    def reset(self, x0: NDArray[np.float64] | None, rng: np.random.Generator) -> None:
        if x0 is None:
            self._x = np.zeros(self.system.n_states)
        else:
            self._x = np.array(x0, dtype=float).reshape(-1)
            if self._x.shape != (self.system.n_states,):
                raise ValidationError("x0", f"expected {self.system.n_states} states, got shape {np.shape(x0)}")
        self._u = np.zeros(self.n_inputs)
        self._rng = rng

    def _matrices(self, h: float) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        key = round(h, 15)
        if key not in self._cache:
            Ad, (Bd, Fd) = zoh_discretize(self.system.A, [self.system.B, self.system.F], h)
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = (Ad, Bd, Fd)
        return self._cache[key]

    def advance(self, u: NDArray[np.float64], w: NDArray[np.float64], h: float) -> None:
        if h <= 0:
            return
        Ad, Bd, Fd = self._matrices(h)
        self._u = np.asarray(u, dtype=float)
        self._x = Ad @ self._x + Bd @ self._u + (Fd @ w if Fd.shape[1] else 0.0)

    def state(self) -> NDArray[np.float64]:
        return self._x.copy()

    def outputs(self) -> NDArray[np.float64]:
        return self.system.C @ self._x + self.system.D @ self._u

    def measure(self) -> NDArray[np.float64]:
        y = self.outputs()
        return y + self._std * self._rng.standard_normal(self.n_outputs) if np.any(self._std) else y

    def signals(self) -> dict[str, float]:
        return {}


@dataclass(frozen=True)
class SimulationResult:
    """Everything a closed-loop run produced.

    Sampled signals (index k = 0..K-1, at ``t[k] = k Ts``): ``y_meas`` (K, p),
    ``y_true`` (K, p), ``x_hat`` (K, n) or None, ``u`` (K, m) the commands,
    ``ref`` (K, r) or None, ``status`` (K,) of :class:`SolverStatus` values,
    ``solve_time_s`` (K,), ``exit_code`` (K,) (-1 where the controller reports none).
    Fine grid (index j, ``t_fine[0] = 0``): ``y_fine`` (M, p) true outputs,
    ``x_fine`` (M, nx) plant states, ``u_fine`` (M, m) the input acting on the
    plant during the interval that ends at ``t_fine[j]`` (``u_fine[0]`` is the
    initial input), ``signals_fine`` name -> (M,).
    """

    Ts: float
    t: NDArray[np.float64]
    y_meas: NDArray[np.float64]
    y_true: NDArray[np.float64]
    x_hat: NDArray[np.float64] | None
    u: NDArray[np.float64]
    ref: NDArray[np.float64] | None
    status: tuple[SolverStatus, ...]
    solve_time_s: NDArray[np.float64]
    exit_code: NDArray[np.int64]
    t_fine: NDArray[np.float64]
    y_fine: NDArray[np.float64]
    x_fine: NDArray[np.float64]
    u_fine: NDArray[np.float64]
    signals_fine: dict[str, NDArray[np.float64]]
    output_names: tuple[str, ...]
    metadata: dict[str, Any] = field(default_factory=dict)

    def sample_indices_in_fine(self) -> NDArray[np.int64]:
        """Indices ``j`` of the fine grid that coincide with the sampling instants."""
        return np.searchsorted(self.t_fine, self.t - 1e-12 * self.Ts)


def _as_callable(name: str, value: ArrayLike | Callable[[float], ArrayLike] | None, K: int, Ts: float, width: int | None) -> Callable[[int], NDArray[np.float64] | None]:
    if value is None:
        return lambda k: None
    if callable(value):
        return lambda k: np.atleast_1d(np.asarray(value(k * Ts), dtype=float))
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 1:
        return lambda k: arr
    if arr.ndim != 2 or arr.shape[0] < K:
        raise ValidationError(name, f"expected a vector, a callable of t, or an array with >= {K} rows (one per sample)")
    if width is not None and arr.shape[1] != width:
        raise ValidationError(name, f"expected {width} columns, got {arr.shape[1]}")
    return lambda k: arr[k]


def _loop_options(controller: Controller, duration: float, computation_delay: float, fine_steps: int,
                  feedback: str, on_infeasible: str) -> tuple[float, float, float, int, int]:
    """The checked options of :func:`simulate`: ``(Ts, duration, delay, fine_steps, K)``, ``K`` samples."""
    Ts = real_scalar("controller.Ts", controller.Ts, positive=True)
    duration = real_scalar("duration", duration, positive=True)
    delay = real_scalar("computation_delay", computation_delay, nonnegative=True)
    fine_steps = positive_int("fine_steps", fine_steps)
    if feedback not in ("estimate", "true_state", "measurement"):
        raise ValidationError("feedback", f"expected 'estimate', 'true_state' or 'measurement', got {feedback!r}")
    if on_infeasible not in ("hold", "zero"):
        raise ValidationError("on_infeasible", f"expected 'hold' or 'zero', got {on_infeasible!r}")
    K = int(round(duration / Ts))
    if K < 1:
        raise ValidationError("duration", f"shorter than one sample (Ts={Ts})")
    return Ts, duration, delay, fine_steps, K


def _controller_input(plant: Plant, estimator: Estimator | None, feedback: str, y: NDArray[np.float64],
                      u_prev: NDArray[np.float64]) -> NDArray[np.float64]:
    """What the controller receives at a sample: the true state, the measurement ``y`` or the estimate."""
    if feedback == "true_state":
        return plant.state()
    if feedback == "measurement" or estimator is None:
        return y
    return estimator.estimate(y, u_prev)


def _control_step(controller: Controller, xin: ArrayLike, r: NDArray[np.float64] | None, u_prev: NDArray[np.float64],
                  on_infeasible: str) -> tuple[StepResult, NDArray[np.float64], float]:
    """One controller call: its result, the command sent (a non-finite one replaced per ``on_infeasible``)
    and the wall time of the call [s]."""
    m = u_prev.shape[0]
    t0 = time.perf_counter()
    res: StepResult = controller.step(np.asarray(xin, dtype=float), r)
    dt_solve = time.perf_counter() - t0
    u = np.asarray(res.u, dtype=float).reshape(-1)
    if u.shape != (m,):
        raise ValidationError("controller", f"step() returned u of shape {u.shape}, the plant has {m} input(s)")
    if not np.all(np.isfinite(u)):
        u = u_prev.copy() if on_infeasible == "hold" else np.zeros(m)
    return res, u, dt_solve


class _FineGrid:
    """The inter-sample record: time [s], outputs, state, applied input and the plant's signals at each point."""

    def __init__(self, plant: Plant, u: NDArray[np.float64]) -> None:
        x_first = plant.state()
        self.t: list[float] = [0.0]
        self.y: list[NDArray[np.float64]] = [plant.outputs()]
        self.x: list[NDArray[np.float64]] = [x_first]
        self.u: list[NDArray[np.float64]] = [u.copy()]
        self.signals: dict[str, list[float]] = {k: [v] for k, v in plant.signals().items()}

    def record(self, t: float, plant: Plant, u: NDArray[np.float64]) -> None:
        self.t.append(t)
        self.y.append(plant.outputs())
        self.x.append(plant.state())
        self.u.append(u.copy())
        for name, v in plant.signals().items():
            self.signals.setdefault(name, []).append(v)


def _advance_sample(plant: Plant, pending: list[tuple[float, NDArray[np.float64]]], u_applied: NDArray[np.float64],
                    w: NDArray[np.float64], tk: float, Ts: float, fine_steps: int, t_now: float,
                    fine: _FineGrid) -> tuple[NDArray[np.float64], float]:
    """Integrate from ``tk`` to ``tk + Ts`` on the fine grid, splitting where the applied input changes.

    ``pending`` holds ``(time it reaches the plant, command)`` in time order; the commands due are
    applied (and removed) on the way. Returns the input applied at the end and the time reached.
    """
    for j in range(1, fine_steps + 1):
        t_target = tk + Ts * j / fine_steps
        while True:
            nxt = pending[0][0] if pending else math.inf
            if nxt <= t_now + 1e-15:
                u_applied = pending.pop(0)[1]
                continue
            t_stop = min(t_target, nxt)
            plant.advance(u_applied, w, t_stop - t_now)
            t_now = t_stop
            if t_stop >= t_target - 1e-15:
                break
        t_now = t_target
        fine.record(t_now, plant, u_applied)
    return u_applied, t_now


def _reset_all(plant: Any, controller: Any, estimator: Any, x0: ArrayLike | None,
               seed: int | np.random.SeedSequence | None) -> np.random.SeedSequence:
    """Reset plant (from ``x0``, its noise generator seeded by ``seed``), controller and estimator; return
    the seed sequence (recorded in the result's metadata)."""
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    plant.reset(None if x0 is None else np.asarray(x0, dtype=float), np.random.default_rng(ss))
    controller.reset()
    if estimator is not None:
        estimator.reset()
    return ss


def simulate(
    plant: Plant,
    controller: Controller,
    *,
    duration: float,
    x0: ArrayLike | None = None,
    estimator: Estimator | None = None,
    feedback: str = "estimate",
    reference: ArrayLike | Callable[[float], ArrayLike] | None = None,
    disturbance: ArrayLike | Callable[[float], ArrayLike] | None = None,
    computation_delay: float = 0.0,
    fine_steps: int = 10,
    seed: int | np.random.SeedSequence | None = 0,
    progress: bool = False,
    on_infeasible: str = "hold",
) -> SimulationResult:
    """Run the sampled-data closed loop for ``duration`` seconds.

    Parameters
    ----------
    plant : Plant
        The continuous plant (reset here with ``x0`` and a generator from ``seed``).
    controller : Controller
        Sampled at ``controller.Ts``; reset at the start.
    duration : float
        Simulated time [s]; ``K = round(duration / Ts)`` samples.
    x0 : array_like, optional
        Initial plant state (``None``: the plant's rest state).
    estimator : Estimator, optional
        Gives the controller's input from the measurement (required when ``feedback="estimate"``
        and the controller needs a state); ``None`` with ``feedback="estimate"`` passes ``y_k``.
    feedback : {"estimate", "true_state", "measurement"}
        What the controller receives: the estimator's output (or ``y_k`` if none), the true
        plant state (for idealised studies), or the measured outputs.
    reference : array_like or callable, optional
        Per-sample reference: a constant vector, an array with one row per sample, or ``f(t)``.
    disturbance : array_like or callable, optional
        Process disturbance ``w`` held over each sample (same forms); zeros when omitted.
    computation_delay : float
        Seconds between the sample and the moment its command reaches the plant (>= 0).
    fine_steps : int
        Recording points per sample for the inter-sample trajectory.
    seed : int or SeedSequence
        Seeds the plant's noise generator (recorded in ``metadata``).
    progress : bool
        Show a progress bar.
    on_infeasible : {"hold", "zero"}
        What reaches the plant when a step returns a non-finite control (a controller that
        could not compute one, e.g. an infeasible QP with a NaN fallback): the previous
        command (``hold``) or zero. A finite control is applied whatever the status (the
        controller's own fallback); the status is recorded either way.
    """
    Ts, duration, delay, fine_steps, K = _loop_options(controller, duration, computation_delay, fine_steps,
                                                      feedback, on_infeasible)
    ss = _reset_all(plant, controller, estimator, x0, seed)
    m, p, q = plant.n_inputs, plant.n_outputs, plant.n_disturbances
    ref_at = _as_callable("reference", reference, K, Ts, None)
    w_at = _as_callable("disturbance", disturbance, K, Ts, q)

    y_meas = np.empty((K, p))
    y_true = np.empty((K, p))
    U = np.empty((K, m))
    refs: list[NDArray[np.float64]] = []
    xh: list[NDArray[np.float64]] = []
    statuses: list[SolverStatus] = []
    solve_t = np.empty(K)
    codes = np.full(K, -1, dtype=np.int64)

    u_applied = np.zeros(m)
    fine = _FineGrid(plant, u_applied)

    pending: list[tuple[float, NDArray[np.float64]]] = []  # (time it reaches the plant, command)
    u_prev = np.zeros(m)
    t_now = 0.0
    bar = tqdm(total=K, desc="simulate", unit="step", disable=not progress, leave=False)
    for k in range(K):
        tk = k * Ts
        y = plant.measure()
        y_meas[k] = y
        y_true[k] = plant.outputs()
        xin = _controller_input(plant, estimator, feedback, y, u_prev)
        xh.append(np.asarray(xin, dtype=float))
        r = ref_at(k)
        if r is not None:
            refs.append(r)
        res, u, dt_solve = _control_step(controller, xin, r, u_prev, on_infeasible)
        statuses.append(res.status)
        solve_t[k] = res.solve_time_s if res.solve_time_s > 0 else dt_solve
        if res.exit_code is not None:
            codes[k] = res.exit_code
        U[k] = u
        pending.append((tk + delay, u.copy()))
        u_prev = u
        w = w_at(k)
        w = np.zeros(q) if w is None else w
        u_applied, t_now = _advance_sample(plant, pending, u_applied, w, tk, Ts, fine_steps, t_now, fine)
        bar.update(1)
    bar.close()
    return SimulationResult(
        Ts=Ts,
        t=Ts * np.arange(K, dtype=np.float64),
        y_meas=y_meas,
        y_true=y_true,
        x_hat=np.array(xh) if xh and feedback != "measurement" else None,
        u=U,
        ref=np.array(refs) if refs else None,
        status=tuple(statuses),
        solve_time_s=solve_t,
        exit_code=codes,
        t_fine=np.array(fine.t),
        y_fine=np.array(fine.y),
        x_fine=np.array(fine.x),
        u_fine=np.array(fine.u),
        signals_fine={k: np.array(v) for k, v in fine.signals.items()},
        output_names=tuple(plant.output_names),
        metadata={"seed": ss.entropy, "computation_delay": delay, "fine_steps": fine_steps, "duration": duration},
    )
