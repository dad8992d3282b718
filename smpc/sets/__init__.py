"""Polytopes in H-form, maximal positively invariant sets and the terminal set of thesis (6.17).

Everything here is generic (no plant is imported). A :class:`Polytope` is the set
``{x : H x <= h}``; the linear programmes (emptiness, Chebyshev ball, redundancy,
the invariance checks of the MPI algorithm) are solved by HiGHS through its own
Python interface ``highspy`` (one solver object per thread, reused: the same
simplex as :func:`scipy.optimize.linprog`'s ``method="highs"``, without the
wrapper's per-call option checks and matrix conversions, about 5x less time per
LP on these small dense problems; tested against ``linprog`` on random LPs).

Terminal ingredients of chapter 6
---------------------------------
- (6.16): the terminal weight ``S = P`` (see :func:`smpc.lqr.terminal_cost`).
- (6.17): the terminal set ``Xf`` is positively invariant for the closed loop
  ``x+ = (A + B K_LQ) x`` and admissible (``x in X`` and ``K_LQ x in U``) at every
  point; :func:`terminal_set` computes the *maximal* such set
  (:func:`maximal_positively_invariant_set`, Gilbert and Tan 1991, Kolmanovsky and
  Gilbert 1998).
- (6.4): the chance version ``P(x(t+N) not in Xf) <= p_xf`` is turned into a
  deterministic constraint on the mean ``xbar(t+N)`` by :func:`tighten_polytope`
  (Cantelli per facet, union bound over facets: conservative, documented there).

Numerics
--------
States of mechanical systems differ in scale by orders of magnitude (the arm's tip
deflection is ~1e-3, its rates ~1). Every LP here is solved on rows of ``H``
normalised to unit Euclidean norm, and the MPI algorithm additionally works in
coordinates ``z = D^-1 x`` with ``D`` diagonal from the bounding box of ``X``, so
that all bounds are O(1) and the tolerances, which are relative
(``tol * max(1, |b_i|)`` on normalised rows), mean the same in every direction.
HiGHS is run with primal/dual feasibility tolerances of 1e-10 (its defaults are
1e-7, absolute, which is too coarse for a 1e-9 redundancy test).

Modules: :mod:`smpc.sets.lp` (the HiGHS layer every LP goes through), :mod:`smpc.sets.polytope`
(:class:`Polytope`, :class:`ChebyshevBall`), :mod:`smpc.sets.invariant` (MPI sets and their
certificate), :mod:`smpc.sets.terminal` ((6.17), (6.4)); the names below (``__all__``) are importable
from here, the LP layer's (:func:`smpc.sets.lp.lp_max`, :class:`~smpc.sets.lp.LPOutcome`) from its module.
"""

from __future__ import annotations

from smpc.sets.invariant import (
    MPICertificate,
    MPINotConvergedWarning,
    MPIResult,
    maximal_positively_invariant_set,
)
from smpc.sets.lp import LPError
from smpc.sets.polytope import ChebyshevBall, Polytope
from smpc.sets.terminal import cantelli_margins, input_constraint_polytope, terminal_set, tighten_polytope

__all__ = [
    "LPError",
    "Polytope",
    "ChebyshevBall",
    "MPICertificate",
    "MPIResult",
    "MPINotConvergedWarning",
    "maximal_positively_invariant_set",
    "terminal_set",
    "input_constraint_polytope",
    "cantelli_margins",
    "tighten_polytope",
]
