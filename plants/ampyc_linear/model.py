"""The linear example of ampyc's stochastic MPC notebook as an :class:`smpc.systems.LTISystem`.

Source: ``notebooks/sim_SMPC.ipynb`` of ampyc 0.0.3 (ETH Zurich, Intelligent Control Systems;
MIT licence), whose parameters are ``ampyc.params.SMPCParams``: a simplified segway (an
inverted pendulum linearised about upright), Euler-discretised with ``dt = 0.1 s``,

    x(k+1) = A x(k) + B u(k) + w(k),     A = [[1, dt], [dt (g/l - k), 1 - dt c]],   B = [0, dt]'

with ``x = (position [rad], velocity [rad/s])``, one input ``u`` [-] and the disturbance
``w ~ N(0, 5e-4 I)`` entering every state (``F = I``: two disturbances, one input). The
notebook's constraints are ``|x1| <= 30 deg``, ``|x2| <= 45 deg/s``, ``|u| <= 5``; its
weights ``Q = I``, ``R = 10``, horizon ``N = 10``, initial state ``(20 deg, 30 deg/s)``,
40 steps, and a satisfaction level ``p = 0.9`` (``P(x(k) in X) >= 0.9``).

Here every one-sided bound is a :class:`smpc.constraints.ChanceConstraint` with admitted
violation probability ``probability`` (0.1 is the notebook's level read per constraint).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from smpc.constraints import ChanceConstraint
from smpc.errors import ValidationError
from smpc.systems import LTISystem
from smpc.validation import positive_int, real_scalar

__all__ = ["SegwayParameters", "segway_system", "segway_constraints", "segway_weights", "NOTEBOOK"]


@dataclass(frozen=True)
class SegwayParameters:
    """Parameters of ampyc's ``SMPCParams`` (defaults: the notebook's values).

    Parameters
    ----------
    dt : float
        Sample time [s] (0.1).
    k, g, l, c : float
        Spring constant [1/s^2] (4), gravity [m/s^2] (9.81), length [m] (1.3), damping [1/s] (1.5).
    noise_variance : float
        Variance of each component of ``w`` [rad^2, (rad/s)^2] (5e-4; ``Cov(w) = noise_variance I``).
    position_bound_deg, velocity_bound_deg : float
        ``|x1| <= 30 deg``, ``|x2| <= 45 deg/s``.
    input_bound : float
        ``|u| <= 5``.
    q_weight, r_weight : float
        ``Q = q_weight I``, ``R = r_weight`` (1, 10).
    horizon : int
        ``N`` (10).
    x0_deg : tuple of float
        Initial state in degrees and deg/s ((20, 30)).
    steps : int
        Closed-loop steps of the notebook (40).
    """

    dt: float = 0.1
    k: float = 4.0
    g: float = 9.81
    l: float = 1.3
    c: float = 1.5
    noise_variance: float = 5e-4
    position_bound_deg: float = 30.0
    velocity_bound_deg: float = 45.0
    input_bound: float = 5.0
    q_weight: float = 1.0
    r_weight: float = 10.0
    horizon: int = 10
    x0_deg: tuple[float, float] = (20.0, 30.0)
    steps: int = 40

    def __post_init__(self) -> None:
        real_scalar("dt", self.dt, positive=True)
        for name in ("k", "g", "c"):
            real_scalar(name, getattr(self, name))
        real_scalar("l", self.l, positive=True)
        real_scalar("noise_variance", self.noise_variance, nonnegative=True)
        for name in ("position_bound_deg", "velocity_bound_deg", "input_bound", "r_weight"):
            real_scalar(name, getattr(self, name), positive=True)
        real_scalar("q_weight", self.q_weight, nonnegative=True)
        positive_int("horizon", self.horizon, minimum=2)
        positive_int("steps", self.steps)
        if len(self.x0_deg) != 2:
            raise ValidationError("x0_deg", f"expected (position, velocity), got {self.x0_deg!r}")

    @property
    def x0(self) -> NDArray[np.float64]:
        """Initial state [rad, rad/s] (2,)."""
        return np.deg2rad(np.asarray(self.x0_deg, dtype=float))

    @property
    def W(self) -> NDArray[np.float64]:
        """``Cov(w)`` (2, 2) [rad^2, (rad/s)^2]."""
        return self.noise_variance * np.eye(2)


#: the notebook's parameters
NOTEBOOK = SegwayParameters()


def segway_system(params: SegwayParameters = NOTEBOOK) -> LTISystem:
    """The discrete model ``x+ = A x + B u + I w`` (module docstring), ``Ts = dt``."""
    dt = params.dt
    A = np.array([[1.0, dt], [dt * (params.g / params.l - params.k), 1.0 - dt * params.c]])
    B = np.array([[0.0], [dt]])
    return LTISystem(A, B, F=np.eye(2), Ts=dt, state_names=("position", "velocity"), input_names=("u",),
                     disturbance_names=("w_position", "w_velocity"),
                     metadata={"source": "ampyc 0.0.3 notebooks/sim_SMPC.ipynb (ampyc.params.SMPCParams)",
                               "units": {"position": "rad", "velocity": "rad/s", "u": "-"}})


def segway_constraints(params: SegwayParameters = NOTEBOOK, probability: float = 0.1) -> list[ChanceConstraint]:
    """The notebook's six bounds as one-sided chance constraints, each ``P(violation) <= probability``.

    Order: position upper, position lower, velocity upper, velocity lower, input upper, input lower
    (the rows of ampyc's ``A_x``, ``A_u``).
    """
    p = real_scalar("probability", probability, positive=True, high=1.0)
    xp = math.radians(params.position_bound_deg)
    xv = math.radians(params.velocity_bound_deg)
    ub = params.input_bound
    return (ChanceConstraint.box(0, -xp, xp, p, size=2, name="position")
            + ChanceConstraint.box(1, -xv, xv, p, size=2, name="velocity")
            + ChanceConstraint.box(0, -ub, ub, p, size=1, on="input", name="u"))


def segway_weights(params: SegwayParameters = NOTEBOOK) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(Q, R)``: ``q_weight I`` (2, 2) and ``[[r_weight]]`` (1, 1)."""
    return params.q_weight * np.eye(2), np.array([[params.r_weight]])
