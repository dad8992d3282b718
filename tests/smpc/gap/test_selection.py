"""The single-effect ranking's fits (generic: no plant): a nonsmooth candidate fitted in full only where it can
matter (:func:`smpc.gap.selection.fitted_candidates`)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from smpc.gap import GapConfig
from smpc.gap.baseline import compute_baseline
from smpc.gap.selection import fitted_candidates
from smpc.gap.structure import fit_with_structures
from tests.smpc.gap.test_several import CFG, EffectsLibrary, _log


class RoughLibrary(EffectsLibrary):
    """The toy effects, declared nonsmooth: each is fitted with the Nelder-Mead polish of a nonsmooth family."""

    def effect_is_smooth(self, effect: str) -> bool:
        return False


def test_only_the_candidates_that_can_matter_are_fitted_in_full() -> None:
    # reason (issue 24, speed): on a log with an input gain of 1.4 the gain reaches the noise floor, so a candidate
    # whose least-squares fit leaves more than polish_reach times that excess (plus a quarter of the floor) cannot
    # become the verdict and keeps its least-squares fit (polished False); the gain's fit must be its full fit
    # exactly (the same numbers as without the rule), and with polish_reach inf every candidate is fitted in full,
    # the drag's full fit no better than within the reach (its polish would have changed nothing)
    lib, train, test = RoughLibrary(), [_log(3, {"gain": 1.4})], [_log(4, {"gain": 1.4})]
    b = compute_baseline(train, test, lib, CFG, None, {})
    fits = fitted_candidates(b.train, b.test, lib, CFG, b)
    assert fits["gain"].polished and not fits["drag"].polished and not fits["bias"].polished
    fam = lib.family(("gain",))
    full = fit_with_structures(fam, b.train, b.test, CFG, train_sigma=b.ts, test_sigma=b.vs, starts=fam.starts(b.hints),
                               effects=("gain",), smooth=False, base_cost=b.bic_base)
    assert np.array_equal(fits["gain"].theta, full.theta) and fits["gain"].test_gap == full.test_gap
    assert fits["gain"].test_gap < 1.1 * b.floor
    every = fitted_candidates(b.train, b.test, lib, dataclasses.replace(CFG, polish_reach=math.inf), b)
    assert all(f.polished for f in every.values())
    assert np.array_equal(every["gain"].theta, full.theta)
    reach = CFG.polish_reach * max(full.test_gap - b.floor, 0.0) + (CFG.margin - 1.0) * b.floor
    assert every["drag"].test_gap - b.floor > reach


def test_polish_reach_is_validated() -> None:
    # reason: a negative reach has no meaning; the error names the field
    with pytest.raises(ValueError, match="polish_reach"):
        GapConfig(polish_reach=-1.0)
