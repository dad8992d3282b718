"""The resolved configuration of one parameter vector of the arm's gap family, and the sensors' static map.

:class:`plants.flexible_arm.gap_family.ArmGapFamily` turns a parameter vector ``theta`` into a
:class:`SegmentConfig` (the rig's matrices with the effects that shape them, and the nonlinear effects'
parameters); the segment simulators (:mod:`plants.flexible_arm.gap_segments`, the compiled kernels) read
only it.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plants.flexible_arm.effects import SensorNonlinearity
from plants.flexible_arm.gap_backlash import TWO_BODY_MIN_INERTIA

__all__ = ["SegmentConfig", "linear_dynamics", "measured"]


@dataclass(frozen=True)
class SegmentConfig:
    """Everything the batch simulator needs for one parameter vector.

    Attributes
    ----------
    n : int
        Model states.
    A, B : ndarray, (n, n) and (n,)
        Continuous-time dynamics and the torque's input vector.
    th_row, wg_row, vel_row : ndarray, (n,)
        Output rows of the hub angle [rad], the gauge's tip deflection [m] and the hub velocity [rad/s].
    scale, offset : tuple of float
        The sensors' scale and offset (theta, w_tip).
    tau_max : float
        Torque limit [N m].
    gain : float
        Torque gain.
    delay : float
        Input delay [s].
    friction : tuple of float or None
        ``tau_c, tau_s`` [N m], the Stribeck velocity [rad/s] (0: constant slip torque), the bristle stiffness
        [N m/rad] (0: rigid stick) and damping [N m s/rad].
    softening : tuple or None
        ``eps, w_ref, g1, w1^2, row, shape, knee`` of the softening law.
    backlash : tuple of float or None
        Half gap [rad], motor inertia [kg m^2], contact frequency [Hz], damping ratio.
    state_scale : ndarray, (n,)
        Typical size of each state (for the segment-state fit).
    sensor_map : SensorNonlinearity or None
        The sensors' static characteristic, if any.
    play_seen : float
        The share of a backlash's play the angle sensor reads: 1 on the motor side of the play (the potentiometer
        reads fork + play, the rig's), 0 on the arm side (the fork alone).
    """

    n: int
    A: NDArray[np.float64]
    B: NDArray[np.float64]
    th_row: NDArray[np.float64]
    wg_row: NDArray[np.float64]
    vel_row: NDArray[np.float64]
    scale: tuple[float, float]
    offset: tuple[float, float]
    tau_max: float
    gain: float
    delay: float
    friction: tuple[float, float, float, float, float] | None
    softening: tuple[float, float, float, float, int, float, float] | None
    backlash: tuple[float, float, float, float] | None
    state_scale: NDArray[np.float64]
    sensor_map: SensorNonlinearity | None = None
    play_seen: float = 1.0

    @cached_property
    def dynamics_key(self) -> tuple[Any, ...]:
        """What the sampled linear part depends on (the matrices, the output rows, the softening's state row), by
        value: the discretisations, closed-form tables and forced increments are shared by the configurations
        of every parameter vector that leaves them unchanged (friction, backlash and sensor parameters)."""
        return (self.n, self.A.tobytes(), self.B.tobytes(), self.th_row.tobytes(), self.wg_row.tobytes(),
                self.softening[4] if self.softening is not None else None)

    @property
    def two_body(self) -> bool:
        """Backlash behind a reflected inertia >= TWO_BODY_MIN_INERTIA, without softening (then simulated as two
        bodies, :mod:`plants.flexible_arm.gap_backlash`, with friction, if any, on the shaft; with softening, or a
        smaller inertia, the input-only model)."""
        return (self.backlash is not None and self.backlash[1] >= TWO_BODY_MIN_INERTIA
                and self.softening is None)


def linear_dynamics(c: SegmentConfig) -> bool:
    """No friction, softening or two-body backlash: the state propagates linearly (the outputs may still pass
    through the sensors' static map)."""
    return c.friction is None and c.softening is None and not c.two_body


def measured(c: SegmentConfig, Y: NDArray[np.float64], linearize: bool) -> None:
    """The sensors' static maps on true outputs ``Y`` (B, L, 2), in place: the nonlinearity (the rig's own law,
    :meth:`SensorNonlinearity.apply`; skipped for the linear part, ``linearize``), then scale and offset (as
    :meth:`VirtualRig.measure`)."""
    sn = c.sensor_map
    if sn is not None and not linearize:
        Y[:, :, 0] = sn.apply_theta(Y[:, :, 0])
        Y[:, :, 1] = sn.apply(Y[:, :, 1])
    Y[:, :, 0] = c.scale[0] * Y[:, :, 0] + c.offset[0]
    Y[:, :, 1] = c.scale[1] * Y[:, :, 1] + c.offset[1]
