"""smpc.constraints: one-sided chance constraints (6.2), box helpers, dimension checks, terminal holder (6.4)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smpc.constraints import ChanceConstraint, TerminalConstraint, check_constraints, stack_constraints
from smpc.errors import ValidationError


def test_upper_stores_the_thesis_form() -> None:
    """upper(b, xmax, p) is literally P(b'x >= xmax) <= p: fields equal the arguments exactly."""
    c = ChanceConstraint.upper([0.0, 1.0, 0.0, 0.0], 0.0021, 0.6)
    assert np.array_equal(c.direction, [0.0, 1.0, 0.0, 0.0])
    assert c.bound == 0.0021 and c.probability == 0.6 and c.on == "state"
    assert c.name == "x[1] <= 0.0021"
    assert not c.direction.flags.writeable


def test_lower_is_stored_as_a_negated_upper() -> None:
    """P(chi1 <= -pi) <= 0.6 becomes P(-chi1 >= pi) <= 0.6 (bound +pi > 0, as (6.15) needs); no -0.0 entries."""
    c = ChanceConstraint.lower([1.0, 0.0, 0.0, 0.0], -math.pi, 0.6)
    assert np.array_equal(c.direction, [-1.0, 0.0, 0.0, 0.0])
    assert c.bound == math.pi
    assert not np.any(np.signbit(c.direction[1:]))
    # the event is d'x <= lo, up to the boundary point itself
    assert bool(c.violated(np.array([-4.0, 0, 0, 0]))) and not bool(c.violated(np.array([-3.0, 0, 0, 0])))


def test_box_gives_two_one_sided_constraints_each_with_p() -> None:
    """|chi2| <= 0.0021 at p = 0.6 -> [upper, lower], each with p = 0.6 exactly (the thesis's listing, 6.6)."""
    up, lo = ChanceConstraint.box(1, -0.0021, 0.0021, 0.6, size=4)
    assert (up.probability, lo.probability) == (0.6, 0.6)
    assert up.two_sided and lo.two_sided
    assert np.array_equal(up.direction, [0, 1, 0, 0]) and np.array_equal(lo.direction, [0, -1, 0, 0])
    assert (up.bound, lo.bound) == (0.0021, 0.0021)
    assert (up.name, lo.name) == ("x[1] <= 0.0021", "x[1] >= -0.0021")


def test_box_split_halves_p_and_one_sided_box_keeps_it() -> None:
    """split=True: each side p/2 = 0.3 (Boole gives P(outside) <= 0.6); a single side keeps p = 0.6."""
    cs = ChanceConstraint.box(0, -0.124, 0.124, 0.6, size=1, on="input", split=True)
    assert [c.probability for c in cs] == [0.3, 0.3]
    (only,) = ChanceConstraint.box(0, None, 0.5236, 0.6, size=4, split=True)
    assert only.probability == 0.6 and not only.two_sided
    (lower,) = ChanceConstraint.box(2, -1.0, math.inf, 0.2, size=4)
    assert lower.bound == 1.0 and lower.direction[2] == -1.0


def test_p_equal_one_is_allowed_and_means_mean_only() -> None:
    """Remark 1: p = 1 is valid (mean_only True); with_probability implements step 3's p <- min(1, mu p)."""
    c = ChanceConstraint.upper([1.0], 1.0, 1.0, on="input")
    assert c.mean_only
    c2 = ChanceConstraint.upper([1.0], 1.0, 0.6).with_probability(min(1.0, 1.1 * 0.6))
    assert c2.probability == pytest.approx(0.66, abs=1e-15) and not c2.mean_only


def test_steps_follow_62() -> None:
    """(6.2): states for j > 0 (1..N), inputs for j >= 0 (0..N-1)."""
    assert list(ChanceConstraint.upper([1.0, 0], 1.0, 0.5).steps(3)) == [1, 2, 3]
    assert list(ChanceConstraint.upper([1.0], 1.0, 0.5, on="input").steps(3)) == [0, 1, 2]


def test_equality_and_hash() -> None:
    """Equal fields compare equal and hash equal (usable in sets); any changed field differs."""
    a = ChanceConstraint.upper([0.0, 1.0], 2.0, 0.5)
    b = ChanceConstraint.upper(np.array([0.0, 1.0]), 2.0, 0.5)
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert a != a.with_probability(0.4)


@pytest.mark.parametrize("kwargs, field", [
    (dict(direction=[0.0, 0.0], bound=1.0, probability=0.5), "direction"),
    (dict(direction=[[1.0, 0.0], [0.0, 1.0]], bound=1.0, probability=0.5), "direction"),
    (dict(direction=[1.0, np.nan], bound=1.0, probability=0.5), "direction"),
    (dict(direction=[1.0], bound=math.inf, probability=0.5), "bound"),
    (dict(direction=[1.0], bound=np.nan, probability=0.5), "bound"),
    (dict(direction=[1.0], bound=1.0, probability=0.0), "probability"),
    (dict(direction=[1.0], bound=1.0, probability=1.2), "probability"),
    (dict(direction=[1.0], bound=1.0, probability=-0.1), "probability"),
    (dict(direction=[1.0], bound=1.0, probability=True), "probability"),
    (dict(direction=[1.0], bound=1.0, probability=0.5, on="output"), "on"),
    (dict(direction=[1.0], bound=1.0, probability=0.5, name=3), "name"),
])
def test_validation_names_the_field(kwargs: dict, field: str) -> None:
    """Each bad field raises ValidationError whose .field and message prefix name it."""
    with pytest.raises(ValidationError) as info:
        ChanceConstraint(**kwargs)
    assert info.value.field == field and str(info.value).startswith(field + ":")


@pytest.mark.parametrize("args, kwargs, field", [
    ((4, -1.0, 1.0, 0.5), dict(size=4), "index"),
    ((0, 1.0, -1.0, 0.5), dict(size=4), "lo"),
    ((0, None, None, 0.5), dict(size=4), "hi"),
    ((0, -1.0, 1.0, 0.0), dict(size=4), "probability"),
    ((0, -1.0, 1.0, 0.5), dict(size=0), "size"),
])
def test_box_validation(args: tuple, kwargs: dict, field: str) -> None:
    """box refuses an out-of-range index, lo >= hi, no finite side, bad p, size 0, naming each field."""
    with pytest.raises(ValidationError) as info:
        ChanceConstraint.box(*args, **kwargs)
    assert info.value.field == field


def test_check_dimensions() -> None:
    """check(n, m): a 3-vector on a 4-state system fails on 'direction' and names the constraint."""
    ChanceConstraint.upper([1.0, 0, 0, 0], 1.0, 0.5).check(4, 1)
    ChanceConstraint.upper([1.0], 1.0, 0.5, on="input").check(4, 1)
    with pytest.raises(ValidationError, match=r"direction: constraint 'x\[0\] <= 1' on the state has 3 entries, expected 4"):
        ChanceConstraint.upper([1.0, 0, 0], 1.0, 0.5).check(4, 1)
    with pytest.raises(ValidationError) as info:
        check_constraints([ChanceConstraint.upper([1.0, 0, 0, 0], 1.0, 0.5), ChanceConstraint.upper([1.0, 2.0], 1.0, 0.5, on="input")], 4, 1)
    assert info.value.field == "constraints[1].direction"


def test_stack_selects_by_target() -> None:
    """stack_constraints keeps list order and original indices; an empty selection is (0, d)."""
    cs = (ChanceConstraint.box(1, -0.0021, 0.0021, 0.6, size=4) + ChanceConstraint.box(0, -0.124, 0.124, 0.6, size=1, on="input")
          + ChanceConstraint.box(3, -0.02, 0.02, 0.6, size=4))
    st = stack_constraints(cs, "state", 4)
    assert st.indices == (0, 1, 4, 5) and st.directions.shape == (4, 4)
    assert np.array_equal(st.bounds, [0.0021, 0.0021, 0.02, 0.02])
    su = stack_constraints(cs, "input", 1)
    assert su.indices == (2, 3) and np.array_equal(su.directions, [[1.0], [-1.0]])
    assert stack_constraints(cs[:2], "input", 1).directions.shape == (0, 1)


def test_terminal_constraint_bonferroni() -> None:
    """Xf = unit box (4 faces), p_xf = 0.2: Bonferroni gives 0.05 per face; per_face 0.2; p_xf = 1 -> 1 each."""
    H = np.vstack([np.eye(2), -np.eye(2)])
    t = TerminalConstraint(H, np.ones(4), 0.2)
    assert t.contains_origin() and t.n_faces == 4
    assert [c.probability for c in t.as_chance_constraints()] == [0.05] * 4
    assert [c.probability for c in t.as_chance_constraints("per_face")] == [0.2] * 4
    assert [c.probability for c in TerminalConstraint(H, np.ones(4), 1.0).as_chance_constraints()] == [1.0] * 4
    with pytest.raises(ValidationError) as info:
        TerminalConstraint(H, np.ones(3), 0.2)
    assert info.value.field == "h"
    with pytest.raises(ValidationError) as info:
        TerminalConstraint(np.zeros((1, 2)), [1.0], 0.2)
    assert info.value.field == "H"
    with pytest.raises(ValidationError) as info:
        TerminalConstraint(H, np.ones(4), 0.0)
    assert info.value.field == "probability"
