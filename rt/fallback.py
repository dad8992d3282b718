"""The fallback of :func:`rt.loop.run_loop`: one ``solve(x) -> FallbackAnswer`` over the compiled QP
(:class:`CFallback`) or any Python controller (:class:`PyFallback`), chosen by :func:`as_fallback`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from smpc.errors import ValidationError

#: exit codes of the offline-tightened QP that are usable answers (7: saturated LQR, 8: safe state)
_QP_USABLE_CODES = (0, 1, 3, 4)


@dataclass(frozen=True)
class FallbackAnswer:
    """The fallback's command at one sample.

    Attributes
    ----------
    u : (m,) array
        Command [N m].
    usable : bool
        A solved QP level (False for the saturated-LQR law: a failure for the supervisor).
    exit_code : int
        0, 1, 3, 4 (QP level), 7 (saturated LQR), 8 (safe state, C only).
    """

    u: NDArray[np.float64]
    usable: bool
    exit_code: int


class Fallback(Protocol):
    """What the loop needs from a fallback: a fast, always-answering law of the state estimate."""

    name: str
    n_inputs: int

    def solve(self, x: NDArray[np.float64]) -> FallbackAnswer:
        ...


class CFallback:
    """The compiled QP ladder of a bundle at the loop's state estimate (``CController.solve_state``).

    The C library's own Kalman filter and latching are not used: the loop estimates and supervises.
    """

    name = "c_qp"

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.n_inputs = int(controller.nu)

    def solve(self, x: NDArray[np.float64]) -> FallbackAnswer:
        r = self.controller.solve_state(x)
        return FallbackAnswer(np.array(r.u), r.exit_code in _QP_USABLE_CODES, int(r.exit_code))


class PyFallback:
    """A Python controller as the fallback (:class:`smpc.tightened.TightenedSMPC`, or any Controller)."""

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.n_inputs = int(controller.n_inputs)
        self.name = type(controller).__name__

    def solve(self, x: NDArray[np.float64]) -> FallbackAnswer:
        r = self.controller.step(x)
        u = np.asarray(r.u, dtype=float).reshape(-1)
        usable = bool(r.status.usable) and not r.info.get("fallback", False) and bool(np.all(np.isfinite(u)))
        return FallbackAnswer(u, usable, -1 if r.exit_code is None else int(r.exit_code))


def as_fallback(obj: Any) -> Fallback:
    """Wrap a :class:`rt.binding.CController` (:class:`CFallback`) or a Controller (:class:`PyFallback`)."""
    if hasattr(obj, "solve") and hasattr(obj, "n_inputs") and hasattr(obj, "name"):
        return obj  # already a Fallback
    if hasattr(obj, "solve_state") and hasattr(obj, "nu"):
        return CFallback(obj)
    if hasattr(obj, "step") and hasattr(obj, "n_inputs"):
        return PyFallback(obj)
    raise ValidationError("fallback", f"expected a CController, a Controller or a Fallback, got {type(obj).__name__}")
