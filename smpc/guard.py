"""The solver boundary: third-party calls whose failures become statuses, never escaping exceptions.

Third-party solvers fail in ways their types do not announce. A Rust solver's panic reaches Python
as ``pyo3_runtime.PanicException``, which derives from :class:`BaseException` (Clarabel panics in
its PSD step-length eigen-decomposition, ``Eigval error: Eigen(1)``), so ``except Exception`` lets
it through and it ends whatever called the solver: a Monte Carlo study, the rig's primary worker.

:func:`call_guarded` runs one call and turns anything it raises (a panic, an exception, a
``RecursionError``) into a message; only what a person or the interpreter asked for passes through
(``KeyboardInterrupt``, ``SystemExit``, ``GeneratorExit``: interrupting a long run must still work).
With ``time_limit_s`` the call runs on a worker thread and the caller stops waiting at the limit:
the answer is then ``timed_out`` (a solver that ignores its own time limit cannot stall a study).
The abandoned thread finishes on its own; its result is dropped and the next guarded call gets a
fresh thread. A solver that holds the GIL in native code cannot be preempted by any thread, so the
solvers' own time limits are set as well where they have one.

:func:`finite_or_none` is the check of an answer: a solver that returns NaN or inf has failed.
"""

from __future__ import annotations

import queue
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable, Generic, TypeVar

import numpy as np

__all__ = ["PASS_THROUGH", "GuardedCall", "call_guarded", "describe_exception", "all_finite"]

#: exceptions that are requests to stop, not solver failures: they always propagate
PASS_THROUGH: tuple[type[BaseException], ...] = (KeyboardInterrupt, SystemExit, GeneratorExit)

T = TypeVar("T")


@dataclass(frozen=True)
class GuardedCall(Generic[T]):
    """Outcome of one guarded call.

    Attributes
    ----------
    value : T or None
        What the call returned (``None`` when it failed or timed out).
    error : str or None
        ``"TypeName: message"`` of what it raised, or ``"timed out after ... s"``; ``None`` on success.
    timed_out : bool
    elapsed_s : float
        Wall time the caller waited [s].
    traceback : str
        The formatted traceback of a failure ("" otherwise).
    """

    value: T | None
    error: str | None
    timed_out: bool
    elapsed_s: float
    traceback: str = ""

    @property
    def ok(self) -> bool:
        return self.error is None


def describe_exception(exc: BaseException) -> str:
    """``"TypeName: message"`` (the first line of the message; panics carry long ones)."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".rstrip(": ")


def all_finite(*arrays: Any) -> bool:
    """True when every entry of every array is finite (``None`` entries count as not finite)."""
    for a in arrays:
        if a is None:
            return False
        v = np.asarray(a, dtype=float)
        if not np.all(np.isfinite(v)):
            return False
    return True


def call_guarded(fn: Callable[..., T], *args: Any, time_limit_s: float | None = None, **kwargs: Any) -> GuardedCall[T]:
    """Call ``fn(*args, **kwargs)``; whatever it raises (but :data:`PASS_THROUGH`) becomes ``error``.

    Parameters
    ----------
    fn : callable
    time_limit_s : float, optional
        Stop waiting after this many seconds (the call runs on a worker thread; ``None``: in this
        thread, no overhead).
    """
    t0 = time.perf_counter()
    if time_limit_s is None:
        try:
            return GuardedCall(fn(*args, **kwargs), None, False, time.perf_counter() - t0)
        except PASS_THROUGH:
            raise
        except BaseException as exc:  # noqa: BLE001 - the boundary: a panic is a status
            return GuardedCall(None, describe_exception(exc), False, time.perf_counter() - t0, traceback.format_exc())
    if not time_limit_s > 0:
        from smpc.errors import ValidationError

        raise ValidationError("time_limit_s", f"must be > 0 seconds or None, got {time_limit_s}")
    box: queue.Queue[tuple[bool, Any, str]] = queue.Queue(maxsize=1)

    def work() -> None:
        try:
            box.put((True, fn(*args, **kwargs), ""))
        except BaseException as exc:  # noqa: BLE001 - handed to the caller, which re-raises PASS_THROUGH
            box.put((False, exc, traceback.format_exc()))

    threading.Thread(target=work, name="smpc-guarded-call", daemon=True).start()
    try:
        ok, value, tb = box.get(timeout=time_limit_s)
    except queue.Empty:
        dt = time.perf_counter() - t0
        return GuardedCall(None, f"timed out after {dt:.3g} s (limit {time_limit_s:.3g} s)", True, dt)
    dt = time.perf_counter() - t0
    if ok:
        return GuardedCall(value, None, False, dt)
    if isinstance(value, PASS_THROUGH):
        raise value
    return GuardedCall(None, describe_exception(value), False, dt, tb)
