"""Structural choices of a family (generic: no plant): a parameter that chooses between two structures at its
bounds is held during a fit and the other structure tried after it (:mod:`smpc.gap.structure`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from smpc.gap import GapConfig
from smpc.gap.data import GapData
from smpc.gap.fitting import fit_candidate, white_noise_models
from smpc.gap.structure import HeldFamily, fit_with_structures
from tests.smpc.gap.test_prediction import ToyFamily, _log


class MountedFamily(ToyFamily):
    """The toy double integrator with its gain and the sensor's mounting, ``theta = [gain, mount]``: the sensor
    reads ``(1 - 2 mount) x`` (mount 0: as the base, 1: mounted the other way round, reading minus the position)."""

    structural = (1,)

    def __init__(self) -> None:
        super().__init__(True)
        self.param_names = ("gain", "mount")
        self.lower, self.upper = np.array([0.1, 0.0]), np.array([5.0, 1.0])
        self.initial, self.diff_step = np.array([1.0, 0.0]), np.array([1e-4, 1e-4])

    def starts(self, hint: dict) -> list[np.ndarray]:
        return [self.initial.copy(), np.array([2.0, 0.0])]

    def simulate_segments(self, theta: Any, data: GapData, starts: np.ndarray, length: int, x0: np.ndarray,
                          **kw: Any) -> Any:
        out = super().simulate_segments(np.asarray(theta[:1]), data, starts, length, x0, **kw)
        sign = 1.0 - 2.0 * float(theta[1])
        if kw.get("return_state"):
            return sign * out[0], out[1]
        return sign * out


def _mounted(seed: int) -> GapData:
    d = _log(1.5, 1e-3, seed)
    return GapData(d.name, d.t, d.u, -d.y, d.output_names)  # the sensor reads minus the position


def test_held_family_is_the_family_at_the_held_value() -> None:
    # reason: holding a parameter must give the same simulation as the whole family at that value (exactly: the
    # same call), and its starts are the family's that have the held value, reduced to the free ones
    fam = MountedFamily()
    held = HeldFamily(fam, {1: 1.0})
    d = _mounted(1)
    x0 = np.array([[0.1, -0.2]])
    Yh = held.simulate_segments(np.array([1.5]), d, np.array([0]), 50, x0)
    Yf = fam.simulate_segments(np.array([1.5, 1.0]), d, np.array([0]), 50, x0)
    assert np.array_equal(Yh, Yf)
    assert held.param_names == ("gain",) and held.held_starts(fam.starts({})) == []
    assert [list(s) for s in HeldFamily(fam, {1: 0.0}).starts({})] == [[1.0], [2.0]]


def test_the_other_structure_is_found_where_a_continuous_fit_is_not() -> None:
    # reason: with the sensor mounted the other way round, a fit of the mounting as a continuous parameter from
    # the base's mounting (0) ends between the two (measured 0.87, the gain trading against it: (1 - 2 m) g), a
    # mounting no sensor has; the structure search holds the base's mounting, then fits the other from every start
    # and recovers it exactly with the gain (1.5, within 1 %: noise 1e-3 on a response of order 1) and the
    # held-out gap at the floor (within 10 %)
    fam, cfg = MountedFamily(), GapConfig(segment_s=1.0)
    train, test = [_mounted(1)], [_mounted(2)]
    ts, vs = white_noise_models(train, cfg), white_noise_models(test, cfg)
    base = ToyFamily(False)
    base_cost = fit_candidate(base, train, test, cfg, train_sigma=ts, test_sigma=vs).bic
    cont = fit_candidate(fam, train, test, cfg, train_sigma=ts, test_sigma=vs, starts=fam.starts({}))
    assert 0.01 < cont.params["mount"] < 0.99
    fit = fit_with_structures(fam, train, test, cfg, train_sigma=ts, test_sigma=vs, starts=fam.starts({}),
                              effects=("mounted",), base_cost=base_cost)
    assert fit.params["mount"] == 1.0
    assert fit.params["gain"] == pytest.approx(1.5, rel=0.01)
    assert fit.test_gap == pytest.approx(1.0, rel=0.1)


def test_a_full_fit_after_least_squares_reuses_it_and_is_the_fresh_full_fit() -> None:
    # reason (issue 24, speed): the single-effect ranking fits a nonsmooth candidate by least squares alone first
    # and in full only where it can matter; the full fit with the memo of the first must be the full fit without
    # it to the last bit (it only skips repeating the same least squares), with fewer residual evaluations, and
    # the least-squares fit must say it is not polished and cost no less than the full fit's (the polish only
    # keeps what lowers the cost)
    fam, cfg = MountedFamily(), GapConfig(segment_s=1.0)
    train, test = [_mounted(1)], [_mounted(2)]
    ts, vs = white_noise_models(train, cfg), white_noise_models(test, cfg)
    kw: dict[str, Any] = {"train_sigma": ts, "test_sigma": vs, "starts": fam.starts({}), "effects": ("mounted",),
                          "smooth": False}
    memo: dict = {}
    ls = fit_with_structures(fam, train, test, cfg, refine="least_squares", memo=memo, **kw)
    full = fit_with_structures(fam, train, test, cfg, refine="full", memo=memo, **kw)
    fresh = fit_with_structures(fam, train, test, cfg, **kw)
    assert not ls.polished and full.polished and fresh.polished
    assert np.array_equal(full.theta, fresh.theta) and full.test_gap == fresh.test_gap and full.bic == fresh.bic
    assert full.nfev < fresh.nfev
    assert ls.bic >= full.bic
    with pytest.raises(ValueError, match="refine"):
        fit_candidate(fam, train, test, cfg, train_sigma=ts, test_sigma=vs, refine="polish")


def test_a_refit_holds_first_the_structure_its_start_prefers() -> None:
    # reason (issue 24, speed): a chaotic fit refitted over its horizon starts from the standard fit; where its
    # structure flipped costs less there (the speed benchmark's backlash: the arm side at 0.5 s, the motor side at
    # 60 ms), the refit holds the flipped one first instead of fitting the other in full and discarding it. On the
    # mounted toy (the sensor reads minus the position) a start at the base's mounting (0) is flipped to 1, the
    # cheaper by far; a start already at 1 is kept as it is; a family without structural parameters is unchanged
    from types import SimpleNamespace

    from smpc.gap.fitting import predict_logs
    from smpc.gap.selection import _preferred_structure

    fam, cfg = MountedFamily(), GapConfig(segment_s=1.0)
    train = [_mounted(1)]
    b = SimpleNamespace(ts=white_noise_models(train, cfg))
    start = np.array([1.5, 0.0])
    got = _preferred_structure(fam, start, train, b, cfg)  # type: ignore[arg-type]
    assert list(got) == [1.5, 1.0]
    costs = [sum(p.sse for p in predict_logs(fam, th, train, b.ts, cfg)) for th in (start, got)]
    assert costs[1] < 0.01 * costs[0]
    assert list(_preferred_structure(fam, got, train, b, cfg)) == [1.5, 1.0]  # type: ignore[arg-type]
    plain = ToyFamily(True)
    assert list(_preferred_structure(plain, np.array([1.5]), train, b, cfg)) == [1.5]  # type: ignore[arg-type]
