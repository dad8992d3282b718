"""The solver boundary: panics (BaseException), exceptions and hangs become messages; interrupts pass."""

from __future__ import annotations

import time

import numpy as np
import pytest

from smpc.errors import ValidationError
from smpc.guard import all_finite, call_guarded, describe_exception


class FakePanic(BaseException):
    """Stands in for ``pyo3_runtime.PanicException``: a BaseException, not an Exception."""


def _panic() -> None:
    raise FakePanic("Eigval error: Eigen(1)\nstack backtrace: ...")


def test_a_panic_becomes_a_message_with_its_first_line_and_traceback() -> None:
    call = call_guarded(_panic)
    assert not call.ok and call.value is None and not call.timed_out
    assert call.error == "FakePanic: Eigval error: Eigen(1)"  # the first line only: panics carry long texts
    assert "_panic" in call.traceback


def test_the_same_through_the_worker_thread() -> None:
    call = call_guarded(_panic, time_limit_s=5.0)
    assert call.error == "FakePanic: Eigval error: Eigen(1)" and "_panic" in call.traceback


@pytest.mark.parametrize("limit", [None, 5.0])
def test_interrupts_are_not_solver_failures(limit: float | None) -> None:
    def stop() -> None:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        call_guarded(stop, time_limit_s=limit)


def test_a_hang_is_cut_at_the_limit() -> None:
    """A call that sleeps 3 s under a 0.2 s limit: the caller waits about 0.2 s (an upper bound of
    2 s leaves room for a loaded machine) and gets ``timed_out``."""
    t0 = time.perf_counter()
    call = call_guarded(time.sleep, 3.0, time_limit_s=0.2)
    waited = time.perf_counter() - t0
    assert call.timed_out and not call.ok and "timed out" in call.error
    assert 0.19 <= waited < 2.0


def test_values_pass_and_bad_limits_name_the_field() -> None:
    assert call_guarded(lambda a, b=1: a + b, 2, b=3).value == 5
    assert call_guarded(lambda: 7, time_limit_s=1.0).value == 7
    with pytest.raises(ValidationError, match="^time_limit_s"):
        call_guarded(lambda: 0, time_limit_s=0.0)


def test_describe_and_finite() -> None:
    assert describe_exception(ValueError("")) == "ValueError"
    assert all_finite(np.ones(3), 1.0) and not all_finite(np.array([1.0, np.nan])) and not all_finite(None)
