"""Hub friction: the Karnopp model (3.61) and its Stribeck variant.

Both are stateless maps ``(hub velocity, holding torque) -> friction torque``
where the *holding torque* ``tau_e`` is the friction torque that would keep
the hub at rest at this instant (the external torque on the hub in (3.61)).
The plant computes it (see :mod:`plants.flexible_arm.dynamics`); the friction
model only decides between stick and slip::

    tau_f = F(theta')                  if |theta'| > d      (slip)
          = sat(tau_e, tau_s)          otherwise            (stick / breakaway)

Karnopp: ``F(v) = tau_c sgn(v)``. Stribeck:
``F(v) = (tau_c + (tau_s - tau_c) exp(-(|v|/v_s)^delta)) sgn(v) + sigma v``.
Torques in N m, velocities in rad/s.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import ValidationError
from smpc.validation import real_scalar

if TYPE_CHECKING:  # annotations only: params imports nothing from here, but the type is all that is needed
    from plants.flexible_arm.params import ArmParameters

__all__ = ["FrictionModel", "KarnoppFriction", "StribeckFriction"]


@runtime_checkable
class FrictionModel(Protocol):
    """Anything that maps hub velocity and holding torque to a friction torque."""

    def torque(self, velocity: ArrayLike, holding_torque: ArrayLike) -> NDArray[np.float64] | float: ...


def _check(tau_s: float, tau_c: float, d: float) -> None:
    real_scalar("tau_s", tau_s, nonnegative=True)
    real_scalar("tau_c", tau_c, nonnegative=True)
    real_scalar("d", d, positive=True)
    if tau_c > tau_s:
        raise ValidationError("tau_c", f"must not exceed tau_s={tau_s}, got {tau_c}")


@dataclass(frozen=True)
class KarnoppFriction:
    """Karnopp friction (3.61).

    Parameters
    ----------
    tau_s : float
        Static friction [N m] (breakaway torque).
    tau_c : float
        Coulomb friction [N m].
    d : float
        Velocity dead zone [rad/s] inside which the hub counts as at rest.
    """

    tau_s: float
    tau_c: float
    d: float

    def __post_init__(self) -> None:
        _check(self.tau_s, self.tau_c, self.d)

    @classmethod
    def from_params(cls, params: ArmParameters) -> "KarnoppFriction":
        """From :class:`~plants.flexible_arm.params.ArmParameters` (tau_s, tau_c, d)."""
        return cls(params.tau_s, params.tau_c, params.d)

    def slip_torque(self, velocity: ArrayLike) -> NDArray[np.float64]:
        """``F(v) = tau_c sgn(v)``."""
        return self.tau_c * np.sign(np.asarray(velocity, dtype=float))

    def torque(self, velocity: ArrayLike, holding_torque: ArrayLike) -> NDArray[np.float64] | float:
        v = np.asarray(velocity, dtype=float)
        te = np.asarray(holding_torque, dtype=float)
        out = np.where(np.abs(v) > self.d, self.slip_torque(v), np.clip(te, -self.tau_s, self.tau_s))
        return float(out) if out.ndim == 0 else out


@dataclass(frozen=True)
class StribeckFriction:
    """Stribeck friction with the Karnopp dead zone.

    Parameters
    ----------
    tau_s, tau_c, d : float
        As for :class:`KarnoppFriction`.
    v_s : float
        Stribeck velocity [rad/s]: the slip torque falls from tau_s towards
        tau_c over about this speed.
    delta : float
        Shape exponent (2 = Gaussian, the usual choice).
    sigma : float
        Viscous coefficient [N m s/rad].
    """

    tau_s: float
    tau_c: float
    d: float
    v_s: float = 0.05
    delta: float = 2.0
    sigma: float = 0.0

    def __post_init__(self) -> None:
        _check(self.tau_s, self.tau_c, self.d)
        real_scalar("v_s", self.v_s, positive=True)
        real_scalar("delta", self.delta, positive=True)
        real_scalar("sigma", self.sigma, nonnegative=True)

    @classmethod
    def from_params(cls, params: ArmParameters, *, v_s: float = 0.05, delta: float = 2.0, sigma: float = 0.0) -> "StribeckFriction":
        """From arm parameters plus the Stribeck shape."""
        return cls(params.tau_s, params.tau_c, params.d, v_s, delta, sigma)

    def slip_torque(self, velocity: ArrayLike) -> NDArray[np.float64]:
        v = np.asarray(velocity, dtype=float)
        mag = self.tau_c + (self.tau_s - self.tau_c) * np.exp(-np.power(np.abs(v) / self.v_s, self.delta))
        return mag * np.sign(v) + self.sigma * v

    def torque(self, velocity: ArrayLike, holding_torque: ArrayLike) -> NDArray[np.float64] | float:
        v = np.asarray(velocity, dtype=float)
        te = np.asarray(holding_torque, dtype=float)
        out = np.where(np.abs(v) > self.d, self.slip_torque(v), np.clip(te, -self.tau_s, self.tau_s))
        return float(out) if out.ndim == 0 else out
