"""Nonlinear arm dynamics: the linear model (3.62) with saturation and hub friction.

::

    tau_a  = sat(tau_cmd)                         drive limit (2.4)
    u      = tau_a - tau_f                        (3.62) input
    tau_f  = friction(theta_hub', tau_hold)       (3.61)

``tau_hold`` is the friction torque that keeps the hub at rest at this
instant: from (3.59), ``theta_hub'' = u (1/J + sum phi_i'(0)^2)
- sum phi_i'(0) (w_i^2 delta_i + 2 xi w_i delta_i')``, so ``theta_hub'' = 0``
needs ``u* = sum phi_i'(0)(w_i^2 delta_i + 2 xi w_i delta_i') / (1/J + sum phi_i'(0)^2)``
and ``tau_hold = tau_a - u*``.

:func:`simulate_open_loop` integrates a piecewise-constant torque sequence with
fixed-step RK4 (friction evaluated at every stage, the usual practice with the
Karnopp dead zone). The sampled-data closed loop lives in :mod:`smpc`'s
simulator (a later issue); this module is the plant's physics.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plants.flexible_arm.actuator import TorqueSaturation
from plants.flexible_arm.friction import FrictionModel
from plants.flexible_arm.model import ArmModel
from smpc.errors import ValidationError
from smpc.validation import positive_int, real_scalar

__all__ = ["ArmDynamics", "OpenLoopTrajectory", "simulate_open_loop"]


@dataclass(frozen=True)
class ArmDynamics:
    """The continuous nonlinear arm.

    Parameters
    ----------
    model : ArmModel
        Linear part (modes, damping, inertia).
    friction : FrictionModel or None
        Hub friction; ``None`` for none.
    saturation : TorqueSaturation or None
        Drive limit; ``None`` for an ideal drive.
    """

    model: ArmModel
    friction: FrictionModel | None = None
    saturation: TorqueSaturation | None = None
    # derived in __post_init__ from the model (not arguments, not compared, not shown)
    _A: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _B: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _C: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _hold_num: NDArray[np.float64] = field(init=False, repr=False, compare=False)
    _hold_den: float = field(init=False, repr=False, compare=False)
    _vel_row: NDArray[np.float64] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        sys = self.model.continuous
        object.__setattr__(self, "_A", np.array(sys.A))
        object.__setattr__(self, "_B", np.array(sys.B[:, 0]))
        object.__setattr__(self, "_C", np.array(sys.C))
        N = self.model.n_modes
        s = self.model.hub_slopes
        w = self.model.omegas
        object.__setattr__(self, "_hold_num", np.concatenate([[0.0], s * w**2, [0.0], s * 2 * self.model.xi * w]))
        object.__setattr__(self, "_hold_den", 1.0 / self.model.J + float(np.sum(s**2)))
        object.__setattr__(self, "_vel_row", np.concatenate([np.zeros(N + 1), [1.0], s]))

    @property
    def n_states(self) -> int:
        return self.model.continuous.n_states

    def hub_velocity(self, x: NDArray[np.float64]) -> float:
        """``theta_hub' = alpha' + sum phi_i'(0) delta_i'`` [rad/s]."""
        return float(self._vel_row @ x)

    def forces(self, x: NDArray[np.float64], tau_cmd: float) -> tuple[float, float]:
        """Applied drive torque and friction torque [N m] at state ``x``."""
        tau_a = tau_cmd if self.saturation is None else float(self.saturation.apply(tau_cmd))
        if self.friction is None:
            return tau_a, 0.0
        u_star = float(self._hold_num @ x) / self._hold_den
        tau_f = float(self.friction.torque(self.hub_velocity(x), tau_a - u_star))
        return tau_a, tau_f

    def rhs(self, x: NDArray[np.float64], tau_cmd: float, disturbance: float = 0.0) -> NDArray[np.float64]:
        """State derivative for commanded torque ``tau_cmd`` [N m] plus an additive torque disturbance."""
        tau_a, tau_f = self.forces(x, tau_cmd + disturbance)
        return self._A @ x + self._B * (tau_a - tau_f)

    def outputs(self, x: ArrayLike) -> NDArray[np.float64]:
        """``[theta_hub, w_tip]`` for a state or a stack of states (rows)."""
        return np.asarray(x) @ self._C.T


@dataclass(frozen=True)
class OpenLoopTrajectory:
    """Result of :func:`simulate_open_loop`.

    Attributes
    ----------
    t : (K+1,) array
        Times [s].
    x : (K+1, n) array
        States.
    y : (K+1, 2) array
        ``[theta_hub (rad), w_tip (m)]``.
    tau_applied : (K,) array
        Torque after saturation over each step [N m] (at the step's start).
    tau_friction : (K,) array
        Friction torque at each step's start [N m].
    """

    t: NDArray[np.float64]
    x: NDArray[np.float64]
    y: NDArray[np.float64]
    tau_applied: NDArray[np.float64]
    tau_friction: NDArray[np.float64]


def simulate_open_loop(dynamics: ArmDynamics, x0: ArrayLike, torque: ArrayLike, dt: float, *, substeps: int = 1) -> OpenLoopTrajectory:
    """Integrate the arm under a torque sequence held constant over each step.

    Parameters
    ----------
    dynamics : ArmDynamics
        The plant.
    x0 : (n,) array
        Initial state.
    torque : (K,) array
        Commanded torque over ``[k dt, (k+1) dt)`` [N m].
    dt : float
        Step [s].
    substeps : int
        RK4 steps per input step (the integration step is ``dt / substeps``).
    """
    n = dynamics.n_states
    x = np.array(x0, dtype=float).reshape(-1)
    if x.shape != (n,):
        raise ValidationError("x0", f"expected {n} states, got shape {np.shape(x0)}")
    tau = np.asarray(torque, dtype=float).reshape(-1)
    if not np.all(np.isfinite(tau)):
        raise ValidationError("torque", "must be finite")
    dt = real_scalar("dt", dt, positive=True)
    m = positive_int("substeps", substeps)
    h = dt / m
    K = tau.size
    X = np.empty((K + 1, n))
    X[0] = x
    ta = np.empty(K)
    tf = np.empty(K)
    f = dynamics.rhs
    for k in range(K):
        u = float(tau[k])
        ta[k], tf[k] = dynamics.forces(x, u)
        for _ in range(m):
            k1 = f(x, u)
            k2 = f(x + 0.5 * h * k1, u)
            k3 = f(x + 0.5 * h * k2, u)
            k4 = f(x + h * k3, u)
            x = x + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        X[k + 1] = x
    t = dt * np.arange(K + 1, dtype=float)
    return OpenLoopTrajectory(t, X, dynamics.outputs(X), ta, tf)
