"""Linear state-space model of the arm, thesis (3.59)-(3.62).

State ``chi = [alpha, delta_1..N, alpha', delta_1'..N']`` (rad, sqrt(kg) m,
rad/s, sqrt(kg) m/s), input ``u = tau - tau_f`` [N m], outputs
``y = [theta_hub (rad), w(L) (m)]``::

    J alpha''                                   = u
    delta_i'' + 2 xi w_i delta_i' + w_i^2 delta_i = phi'_pi(0) u
    theta_hub = alpha + sum_i phi'_pi(0) delta_i
    w(L)      = sum_i phi_ci(L) delta_i

Sign convention (REFERENCE.md): a positive torque gives a positive hub
acceleration and, at first, a negative tip deflection (the tip lags), because
``phi'_pi(0) > 0`` and ``phi_ci(L) < 0`` for the first mode.

The disturbance input ``F`` is ``B``: an additive torque disturbance, as in
the example of chapter 6.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from plants.flexible_arm.modes import BeamBoundary, ModeShape, compute_modes
from plants.flexible_arm.params import ArmParameters, resolve_parameters
from smpc.errors import ValidationError
from smpc.systems import IntegralAugmentation, LTISystem, augment_integral
from smpc.validation import positive_int, real_scalar

__all__ = ["ArmModel", "arm_model", "InertiaChoice"]

InertiaChoice = Literal["3.20", "offsets"]


@dataclass(frozen=True, init=False)
class ArmModel:
    """The arm's assumed-modes model with ``n_modes`` flexural modes.

    Parameters
    ----------
    params : ArmParameters
        Physical parameters.
    n_modes : int
        Number of flexural modes N (the thesis's control model uses 1).
    xi : float, optional
        Modal damping ratio (default ``params.xi``), the same for every mode.
    inertia : {"3.20", "offsets"}
        Rigid-body inertia in ``B``: ``"3.20"`` (default, the thesis's model,
        :attr:`ArmParameters.J`) or ``"offsets"`` (Section 4.2.2,
        :attr:`ArmParameters.J_with_offsets`). The modes always use (3.36),
        which ignores the offsets.
    """

    params: ArmParameters
    n_modes: int
    xi: float  # the damping ratio used (params.xi when none is given)
    inertia: InertiaChoice

    def __init__(self, params: ArmParameters, n_modes: int = 1, xi: float | None = None,
                 inertia: InertiaChoice = "3.20") -> None:
        set_ = object.__setattr__
        set_(self, "params", params)
        set_(self, "n_modes", n_modes)
        positive_int("n_modes", n_modes)
        set_(self, "xi", params.xi if xi is None else real_scalar("xi", xi, low=0.0, high=1.0, high_inclusive=False))
        set_(self, "inertia", inertia)
        if inertia not in ("3.20", "offsets"):
            raise ValidationError("inertia", f"expected '3.20' or 'offsets', got {inertia!r}")

    @cached_property
    def modes(self) -> tuple[ModeShape, ...]:
        """The ``n_modes`` mass-normalised flexural modes."""
        return compute_modes(BeamBoundary.from_params(self.params), self.n_modes)

    @property
    def J(self) -> float:
        """Rigid-body inertia used in ``B`` [kg m^2]."""
        return self.params.J if self.inertia == "3.20" else self.params.J_with_offsets

    @property
    def omegas(self) -> NDArray[np.float64]:
        """Natural frequencies w_i [rad/s]."""
        return np.array([m.omega for m in self.modes])

    @property
    def hub_slopes(self) -> NDArray[np.float64]:
        """``phi'_pi(0)`` for each mode."""
        return np.array([m.slope_at_hub for m in self.modes])

    @property
    def tip_gains(self) -> NDArray[np.float64]:
        """``phi_ci(L)`` for each mode."""
        return np.array([m.tip_deflection_gain for m in self.modes])

    @property
    def state_names(self) -> tuple[str, ...]:
        N = self.n_modes
        return ("alpha",) + tuple(f"delta{i}" for i in range(1, N + 1)) + ("alpha_dot",) + tuple(f"delta{i}_dot" for i in range(1, N + 1))

    @cached_property
    def continuous(self) -> LTISystem:
        """Continuous-time model (3.62): ``x' = A x + B u + F w``, ``y = C x``, with ``F = B``."""
        N = self.n_modes
        n = 2 * N + 2
        w = self.omegas
        s = self.hub_slopes
        A = np.zeros((n, n))
        A[: N + 1, N + 1:] = np.eye(N + 1)
        for i in range(N):
            A[N + 2 + i, 1 + i] = -w[i] ** 2
            A[N + 2 + i, N + 2 + i] = -2.0 * self.xi * w[i]
        B = np.zeros((n, 1))
        B[N + 1, 0] = 1.0 / self.J
        B[N + 2:, 0] = s
        C = np.zeros((2, n))
        C[0, 0] = 1.0
        C[0, 1:N + 1] = s
        C[1, 1:N + 1] = self.tip_gains
        return LTISystem(A, B, C, None, B.copy(), None, self.state_names, ("u",), ("theta_hub", "w_tip"), ("w_torque",),
                         {"plant": "flexible_arm", "params": self.params.name, "n_modes": N, "xi": self.xi,
                          "J": self.J, "J_source": self.inertia})

    def discrete(self, Ts: float) -> LTISystem:
        """Exact ZOH discretisation at sample time ``Ts`` [s]."""
        return self.continuous.discretize(Ts)

    def with_integral(self, Ts: float | None = None) -> IntegralAugmentation:
        """Model with the integral of the hub-angle error ``z' = r - theta_hub`` (4.7.3, Comparison 5).

        ``Ts=None`` gives the continuous augmentation; otherwise its exact ZOH
        discretisation (reference held over a sample).
        """
        aug = augment_integral(self.continuous, 0, name="int_e_theta")
        return aug if Ts is None else aug.discretize(Ts)

    def clamped_frequency(self) -> float:
        """First natural frequency with the hub clamped (J0 -> inf) [rad/s] (4.5: about 1.2 Hz)."""
        p = self.params
        return compute_modes(BeamBoundary(p.L, p.rho, p.EI, math.inf, p.Mp, p.Jp), 1)[0].omega


def arm_model(params: str | ArmParameters | None = None, n_modes: int = 1, **kw: Any) -> ArmModel:
    """Convenience: :class:`ArmModel` from a set name, file path or parameters (``kw``: ``xi``, ``inertia``)."""
    return ArmModel(resolve_parameters(params), n_modes, **kw)
