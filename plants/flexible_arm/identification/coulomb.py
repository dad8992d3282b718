"""Thesis 4.6: Coulomb friction from the equivalent damping of a free hub oscillation."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.signal
from numpy.typing import ArrayLike

from plants.flexible_arm.actuator import TorqueSaturation
from plants.flexible_arm.dynamics import ArmDynamics, OpenLoopTrajectory, simulate_open_loop
from plants.flexible_arm.friction import KarnoppFriction
from plants.flexible_arm.identification.checks import FloatArray, checked_vector
from plants.flexible_arm.identification.decrement import LogDecrementResult, log_decrement
from plants.flexible_arm.model import ArmModel
from smpc.errors import ValidationError
from smpc.validation import positive_int, real_scalar


class DecaySimulator(Protocol):
    """Anything that simulates the free decay for a candidate Coulomb torque."""

    def deflection(self, tau_c: float) -> tuple[FloatArray, FloatArray]:
        """Times [s] and tip deflection w(L) [m] for Coulomb friction ``tau_c`` [N m]."""
        ...

    @property
    def period(self) -> float:
        """Expected oscillation period while the hub slips [s]."""
        ...


@dataclass(frozen=True)
class FreeDecayExperiment:
    """The friction experiment of 4.6, simulated: hub free, zero torque, initial tip deflection.

    The arm (:class:`~plants.flexible_arm.model.ArmModel`) starts at rest
    with its tip deflected by ``tip_deflection0`` (all of it in the first
    mode: ``delta_1 = w0 / phi_c1(L)``) and is released; Karnopp friction
    (``tau_s``, candidate ``tau_c``, ``d``) acts on the hub. Integrated by
    :func:`~plants.flexible_arm.dynamics.simulate_open_loop` (RK4, step ``dt``).

    Parameters
    ----------
    model : ArmModel
        Linear part of the plant.
    tau_s : float
        Static friction [N m] (identified first, 4.6: 0.065).
    d : float
        Karnopp dead zone [rad/s].
    tip_deflection0 : float
        Initial tip deflection w(L) [m] (nonzero).
    duration : float
        Simulated time [s].
    dt : float
        Step [s].
    saturation : TorqueSaturation or None
        Drive limit (irrelevant at zero torque; kept for completeness).
    substeps : int
        RK4 steps per sample (integration step ``dt / substeps``).
    """

    model: ArmModel
    tau_s: float
    d: float
    tip_deflection0: float = 0.05
    duration: float = 1.0
    dt: float = 1e-3
    saturation: TorqueSaturation | None = None
    substeps: int = 1

    def __post_init__(self) -> None:
        positive_int("substeps", self.substeps)
        if not isinstance(self.model, ArmModel):
            raise ValidationError("model", f"expected an ArmModel, got {type(self.model).__name__}")
        real_scalar("tau_s", self.tau_s, nonnegative=True)
        real_scalar("d", self.d, positive=True)
        w0 = real_scalar("tip_deflection0", self.tip_deflection0)
        if w0 == 0:
            raise ValidationError("tip_deflection0", "must be nonzero")
        T = real_scalar("duration", self.duration, positive=True)
        h = real_scalar("dt", self.dt, positive=True)
        if T < 2 * h:
            raise ValidationError("duration", f"must cover at least 2 steps of dt = {h}")

    @property
    def period(self) -> float:
        """First-mode period ``2 pi / w_1`` of the free (slipping) arm [s]."""
        return 2.0 * math.pi / float(self.model.omegas[0])

    def initial_state(self) -> FloatArray:
        """State at release: ``delta_1 = w0 / phi_c1(L)``, everything else 0."""
        x0 = np.zeros(self.model.continuous.n_states)
        x0[1] = self.tip_deflection0 / float(self.model.tip_gains[0])
        return x0

    def simulate(self, tau_c: float) -> OpenLoopTrajectory:
        """Free decay with Coulomb friction ``tau_c`` [N m] (``0 <= tau_c <= tau_s``)."""
        tc = real_scalar("tau_c", tau_c, nonnegative=True)
        dyn = ArmDynamics(self.model, KarnoppFriction(self.tau_s, tc, self.d), self.saturation)
        n = int(round(self.duration / self.dt))
        return simulate_open_loop(dyn, self.initial_state(), np.zeros(n), self.dt, substeps=self.substeps)

    def deflection(self, tau_c: float) -> tuple[FloatArray, FloatArray]:
        """Times [s] and true tip deflection w(L) [m] of :meth:`simulate`."""
        tr = self.simulate(tau_c)
        return tr.t, tr.y[:, 1]


def equivalent_damping(t: ArrayLike, w: ArrayLike, period: float, *, n_peaks: int = 3,
                       noise_std: float | None = None) -> LogDecrementResult:
    """Equivalent damping ratio varsigma of a free hub oscillation (4.6).

    The logarithmic decrement (:func:`log_decrement`) of the tip deflection
    over a fixed window: the first ``n_peaks`` positive peaks after release,
    spaced one free-arm period ``period`` apart (so ``n_peaks - 1`` decrements;
    default 3 peaks, two decrements), without detrending.

    Why this window: with Coulomb friction the 7.3 Hz oscillation of the
    slipping hub decays almost linearly and within a few periods the hub
    sticks (tau_s = 0.065 N m); afterwards the beam swings at the clamped
    frequency (~1.2 Hz) with almost no damping and an amplitude set by where
    the hub stopped. Only the slipping peaks carry the friction; peaks of the
    stuck phase are rejected by the spacing test (their spacing is ~6 T).
    With 50 mm of initial deflection at least three slipping peaks exist for
    tau_c up to about 0.012 N m, and the first two decrements grow strictly with
    tau_c.

    Parameters
    ----------
    t, w : (n,) arrays
        Times [s] and tip deflection [m] (uniform sampling).
    period : float
        Period of the slipping oscillation [s] (``2 pi / w_1``).
    n_peaks : int
        Number of leading peaks used (>= 2).
    noise_std : float or None
        Measurement noise std [m] for the peak thresholds (``None``: estimated).
    """
    n = positive_int("n_peaks", n_peaks, minimum=2)
    return log_decrement(t, w, detrend=False, period=period, max_peaks=n, noise_std=noise_std)


@dataclass(frozen=True)
class CoulombFrictionResult:
    """Result of :func:`identify_coulomb_friction`.

    Attributes
    ----------
    tau_c : float
        Estimate [N m]: the root of ``gamma(tau_c) = varsigma``.
    varsigma : float
        Equivalent damping ratio of the measured decay.
    measured : LogDecrementResult
        Its log-decrement analysis (peaks, decrements).
    tau_c_grid : (k,) array
        Candidate Coulomb torques simulated [N m].
    gamma : (k,) array
        Equivalent damping ratio of each simulation.
    increasing : bool
        True if gamma grows with tau_c (it must be strictly monotone).
    """

    tau_c: float
    varsigma: float
    measured: LogDecrementResult
    tau_c_grid: FloatArray
    gamma: FloatArray
    increasing: bool

    def gamma_at(self, tau_c: ArrayLike) -> FloatArray:
        """The PCHIP interpolant ``gamma(tau_c)`` used for the inversion."""
        return scipy.interpolate.PchipInterpolator(self.tau_c_grid, self.gamma)(np.asarray(tau_c, dtype=float))


def identify_coulomb_friction(t: ArrayLike, w: ArrayLike, simulator: DecaySimulator, tau_c_grid: ArrayLike, *,
                              n_peaks: int = 3, noise_std: float | None = None) -> CoulombFrictionResult:
    """Coulomb friction from the equivalent damping of a free hub oscillation (4.6).

    1. varsigma = :func:`equivalent_damping` of the measured deflection ``w``.
    2. For each candidate ``tau_c`` in ``tau_c_grid``, simulate the same
       experiment (``simulator.deflection``) and compute its equivalent damping
       ``gamma(tau_c)`` with the same window.
    3. Check that ``gamma`` is strictly monotone on the grid, interpolate it
       (:class:`scipy.interpolate.PchipInterpolator`, shape preserving so the
       interpolant stays monotone) and solve ``gamma(tau_c) = varsigma`` with
       :func:`scipy.optimize.brentq`.

    Parameters
    ----------
    t, w : (n,) arrays
        Measured times [s] and tip deflection [m] (e.g. the strain gauge).
    simulator : DecaySimulator
        E.g. :class:`FreeDecayExperiment`; its ``period`` sets the peak spacing.
    tau_c_grid : (k,) array
        Strictly increasing candidate Coulomb torques [N m], k >= 3, >= 0.
    n_peaks : int
        Peaks per decay analysis (see :func:`equivalent_damping`).
    noise_std : float or None
        Noise std [m] of the *measured* deflection (``None``: estimated); the
        simulations are noise-free and use their own (tiny) estimate.

    Raises
    ------
    ValidationError
        ``tau_c_grid`` not increasing / too short / gamma not monotone or a
        simulation without enough peaks; ``w`` when varsigma lies outside the
        range of gamma on the grid.
    """
    grid = checked_vector("tau_c_grid", tau_c_grid, min_size=3, nonnegative=True)
    if not np.all(np.diff(grid) > 0):
        raise ValidationError("tau_c_grid", "must be strictly increasing")
    for name in ("deflection", "period"):
        if not hasattr(simulator, name):
            raise ValidationError("simulator", f"expected an object with a {name!r} attribute (see DecaySimulator)")
    period = real_scalar("simulator.period", simulator.period, positive=True)
    measured = equivalent_damping(t, w, period, n_peaks=n_peaks, noise_std=noise_std)
    gam = np.empty(grid.size)
    for j, tc in enumerate(grid):
        ts, ws = simulator.deflection(float(tc))
        try:
            gam[j] = equivalent_damping(ts, ws, period, n_peaks=n_peaks).xi
        except ValidationError as exc:
            raise ValidationError("tau_c_grid", f"the simulation with tau_c = {tc:g} N m gives no usable decay ({exc}); "
                                                "narrow the grid or start from a larger deflection") from exc
    d = np.diff(gam)
    if np.all(d > 0):
        increasing = True
    elif np.all(d < 0):
        increasing = False
    else:
        raise ValidationError("tau_c_grid", f"gamma(tau_c) is not monotone on the grid: {np.round(gam, 5).tolist()}")
    vs = measured.xi
    if not (gam.min() <= vs <= gam.max()):
        raise ValidationError("w", f"the measured equivalent damping {vs:.5g} lies outside gamma on the grid "
                                   f"[{gam.min():.5g}, {gam.max():.5g}]; widen tau_c_grid")
    interp = scipy.interpolate.PchipInterpolator(grid, gam)
    if vs == gam[0]:
        est = float(grid[0])
    elif vs == gam[-1]:
        est = float(grid[-1])
    else:
        est = float(scipy.optimize.brentq(lambda x: float(interp(x)) - vs, float(grid[0]), float(grid[-1]), xtol=1e-12))
    gam.setflags(write=False)
    return CoulombFrictionResult(est, vs, measured, grid, gam, increasing)
