"""The model-family protocol the gap diagnosis works on (no plant knowledge here).

A *model family* is a parametrised simulator: given a parameter vector
``theta`` it simulates the outputs for a log's input from given initial
states, for many segments at once. The diagnosis never looks inside: the
arm's implementation (:mod:`plants.flexible_arm.gap_effects`) reuses the
virtual rig's physics. A *candidate library* builds the family of the base
model augmented with any set of named effects.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, Sequence, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from smpc.errors import ValidationError
from smpc.gap.data import GapData

__all__ = ["ModelFamily", "CandidateLibrary", "RegimeSpec", "BoundedFamily"]


@dataclass(frozen=True)
class RegimeSpec:
    """Which signals define the operating regimes of the localisation.

    Attributes
    ----------
    position_channel : int
        Output channel whose derivative is the velocity of motion (the hub angle).
    deflection_channel : int or None
        Output channel of the deflection amplitude (the tip deflection).
    input_limit : float or None
        Input saturation level [input units]; "near saturation" is ``|u| >= near_limit * input_limit``.
    velocity_threshold : float
        Below it the motion counts as "near zero" [position units / s].
    near_limit : float
        Fraction of ``input_limit`` that counts as near saturation.
    reversal_window_s : float
        Samples within this time of a velocity sign change count as "reversal" [s].
    """

    position_channel: int = 0
    deflection_channel: int | None = 1
    input_limit: float | None = None
    velocity_threshold: float = 0.05
    near_limit: float = 0.9
    reversal_window_s: float = 0.05


@runtime_checkable
class ModelFamily(Protocol):
    """A parametrised model that simulates a log's outputs from initial states.

    Attributes
    ----------
    param_names : tuple of str
        Names of the entries of ``theta`` (``"effect.parameter"`` by convention).
    lower, upper, initial : (q,) arrays
        Bounds and default value of ``theta``.
    diff_step : (q,) array
        Finite-difference step per parameter as a fraction of its range (least-squares Jacobian).

    Notes
    -----
    Optional: ``state_fit_steps(theta) -> int``, the Gauss-Newton steps the segment-state fit of a
    nonlinear configuration needs at most (:func:`smpc.gap.prediction.predict` takes the smaller of it
    and its ``nonlinear_steps``); for linear dynamics behind a static, near-identity output map two
    are enough where stick-slip needs five.

    Optional: ``extension``, a tuple of indices of parameters that extend a nested form which their
    ``initial`` values give back (friction's pre-sliding; 0 is the rigid stick):
    :func:`smpc.gap.attribution.fit_candidate` fits the nested form first and the extension only where
    the nested form removes ``GapConfig.extension_gate`` of the base's misfit or an extension start lowers
    its cost by more than BIC charges for it.

    Optional: ``structural``, a tuple of indices of parameters that choose between two structures at their
    bounds (which side of a play a sensor reads): :func:`smpc.gap.structure.fit_structures` tries each bound
    after the fit and refits from one that lowers the training cost.
    """

    param_names: tuple[str, ...]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]
    initial: NDArray[np.float64]
    diff_step: NDArray[np.float64]

    def n_states(self, theta: NDArray[np.float64]) -> int:
        """Dimension of the state estimated at each segment start."""
        ...

    def state_scale(self, theta: NDArray[np.float64]) -> NDArray[np.float64]:
        """Typical magnitude of each state (finite-difference steps of the state fit), shape (n,)."""
        ...

    def is_linear(self, theta: NDArray[np.float64]) -> bool:
        """True when the outputs are affine in the initial state (one Gauss-Newton step is exact)."""
        ...

    def simulate_segments(self, theta: NDArray[np.float64], data: GapData, starts: NDArray[np.int64], length: int,
                          x0: NDArray[np.float64], *, linearize: bool = False,
                          return_state: bool = False) -> NDArray[np.float64] | tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Outputs of segments driven by the logged input.

        Parameters
        ----------
        theta : (q,) array
        data : GapData
        starts : (B,) int array
            Sample index where each segment starts (input history before it is taken from the log).
        length : int
            Samples per segment.
        x0 : (B, n) array
            State at each segment start.
        linearize : bool
            Simulate only the family's linear part (used for the first state-fit step).
        return_state : bool
            Also return the state after the segment's last step, shape (B, n) (used to chain segments).

        Returns
        -------
        (B, length, p) array
            Predicted measured outputs at the samples ``starts[b] + 0..length-1``
            (and the final states when ``return_state``).
        """
        ...

    def starts(self, theta_hint: dict[str, float]) -> list[NDArray[np.float64]]:
        """Starting points of the parameter fit (multi-start); ``theta_hint`` carries data-driven hints."""
        ...


@runtime_checkable
class CandidateLibrary(Protocol):
    """Candidate effects and how to build the base model augmented with some of them.

    Attributes
    ----------
    effect_ids : tuple of str
        The candidates (for the arm: the virtual rig's canonical ids, possibly fewer).
    regimes : RegimeSpec
    """

    effect_ids: tuple[str, ...]
    regimes: RegimeSpec

    def family(self, effects: Sequence[str]) -> ModelFamily:
        """The base model plus ``effects`` (empty: the base model)."""
        ...

    def separating_experiment(self, a: str, b: str) -> str:
        """A sentence: which experiment would tell effect ``a`` from effect ``b``."""
        ...

    def hints(self, residual_peak_hz: dict[str, float]) -> dict[str, float]:
        """Data-driven hints for the starting points (e.g. the residual's spectral peak per channel) [Hz]."""
        ...

    # Optional: ``effect_channels(effect) -> tuple[str, ...] | None``, the output channels an effect can
    # change by its physics (``None``: all). A library without it declares every effect as acting on every
    # channel; :func:`smpc.gap.attribution.diagnose` reads it with ``getattr``.
    # Optional: ``smallest_effect(effect) -> theta | None``, the parameters of ``family((effect,))`` at the
    # effect's smallest physical size: :func:`smpc.gap.diagnose` checks that a ``none`` could have shown each
    # (otherwise the verdict is ``inconclusive``; :mod:`smpc.gap.power`). Without it only ``detectable`` is given.
    # Optional: ``neutral_value(effect) -> float | None``, the value of a one-parameter effect at which it vanishes
    # (the augmented model is the base model) where that lies inside its bounds (a torque gain's 1): an addition
    # fitted on one side of it is judged against its single fit on that side (:mod:`smpc.gap.several`).
    # Optional: ``effect_is_smooth(effect) -> bool``, whether the augmented model is smooth in its inputs
    # and states (stick-slip friction and backlash are not). A library without it declares no effect
    # smooth (the at-the-floor test of the verdict is then never applied).


class BoundedFamily:
    """``family`` with narrower bounds ``lower``, ``upper`` (shape (q,), inside the family's own): the same
    simulator, its ``initial`` and ``starts`` clipped into the new bounds (duplicates dropped). A fit of one side of a
    parameter's neutral value (:func:`smpc.gap.several._own_side_single`)."""

    def __init__(self, family: ModelFamily, lower: NDArray[np.float64], upper: NDArray[np.float64]) -> None:
        lo, hi = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
        if lo.shape != family.lower.shape or hi.shape != family.upper.shape:
            raise ValidationError("lower, upper", f"expected shape {family.lower.shape}, got {lo.shape} and {hi.shape}")
        if np.any(lo < family.lower) or np.any(hi > family.upper) or np.any(lo > hi):
            raise ValidationError("lower, upper", "expected family.lower <= lower <= upper <= family.upper")
        self._family = family
        self.lower, self.upper = lo, hi
        self.initial = np.clip(np.asarray(family.initial, dtype=float), lo, hi)

    def __getattr__(self, name: str) -> Any:  # the wrapped family's simulator and attributes
        if name == "_family":
            raise AttributeError(name)
        return getattr(self._family, name)

    def starts(self, theta_hint: dict[str, float]) -> list[NDArray[np.float64]]:
        out: list[NDArray[np.float64]] = []
        for s in self._family.starts(theta_hint):
            c = np.clip(np.asarray(s, dtype=float), self.lower, self.upper)
            if not any(np.array_equal(c, o) for o in out):
                out.append(c)
        return out
