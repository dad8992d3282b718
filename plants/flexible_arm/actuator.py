"""The drive: a torque-controlled brushless motor with a current (torque) limit.

Section 2.4: ``tau_max = kt * I_cont = 0.0611 N m/A * 3.51 A = 0.214 N m``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.validation import real_scalar

if TYPE_CHECKING:  # annotations only: params imports nothing from here, but the type is all that is needed
    from plants.flexible_arm.params import ArmParameters

__all__ = ["TorqueSaturation", "drive_torque_limit"]


def drive_torque_limit(kt: float = 0.0611, i_cont: float = 3.51) -> float:
    """Continuous torque limit ``kt * I_cont`` [N m] from the torque constant [N m/A] and current [A]."""
    return real_scalar("kt", kt, positive=True) * real_scalar("i_cont", i_cont, positive=True)


@dataclass(frozen=True)
class TorqueSaturation:
    """Symmetric or asymmetric torque saturation ``tau_min <= tau <= tau_max`` [N m]."""

    tau_max: float
    tau_min: float | None = None

    def __post_init__(self) -> None:
        real_scalar("tau_max", self.tau_max, positive=True)
        lo = -self.tau_max if self.tau_min is None else real_scalar("tau_min", self.tau_min, high=0.0, high_inclusive=False)
        object.__setattr__(self, "tau_min", lo)

    @classmethod
    def from_params(cls, params: ArmParameters) -> "TorqueSaturation":
        """Symmetric saturation at ``params.tau_max``."""
        return cls(params.tau_max)

    def apply(self, tau: ArrayLike) -> NDArray[np.float64] | float:
        """Clip the commanded torque."""
        out = np.clip(np.asarray(tau, dtype=float), self.tau_min, self.tau_max)
        return float(out) if out.ndim == 0 else out

    def is_saturated(self, tau: ArrayLike) -> NDArray[np.bool_]:
        """True where the command lies outside the limits."""
        t = np.asarray(tau, dtype=float)
        return (t > self.tau_max) | (t < self.tau_min)
