"""The independent arm's compiled inner integration (:mod:`experiments.independent_arm._kernel`) against its
pure-Python reference (:func:`experiments.independent_arm.physics._simulate_python`), effect form by form."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

from experiments.independent_arm import physics
from experiments.independent_arm.beam import pinned_modes
from experiments.independent_arm.physics import (Cogging, CompliantBacklash, LuGreFriction, Softening, StribeckFriction, Truth,
                                                arm_modes)

pytest.importorskip("numba")

TS, K, SUB = 0.005, 160, 6  # short run, few sub-steps: the equality does not need the benchmark's resolution
#: Friction: at 6 sub-steps the stiff regularised friction makes RK4 chatter (h |lambda| > 2.8, see
#: experiments/gap_independent.py SUBSTEPS), and the chatter amplifies an ulp of difference to 1e-3-1e-1. With two
#: modes the hub rate is ``omega + s @ qdot``, whose dot product numpy hands to BLAS (OpenBLAS here accumulates it
#: with an FMA: measured, it matches ``fma(s1, q1, s0 q0)`` on 20000 of 20000 random pairs, the kernel's plain sum
#: on 84 %), an ulp apart: 9.5e-2 at 6, 1.0e-11 at 20, 6e-16 at 40 and at 80 sub-steps. With one mode the two
#: paths were bit for bit equal at 6 in earlier installs; in the fresh install of 2026-12-21 (numba 0.68.1, numpy
#: 2.4.6) they differ by 3.5e-3 (u) and 0.31 (theta) at 6 and are bit for bit equal at 10, 20 and 40. So every friction
#: form without a backlash runs at 40 sub-steps, outside the chatter, where the equality tests the kernel and not
#: RK4's instability (with the backlash the runs stay equal at 6; at 40 that run's hub never leaves the play and
#: the deflection is exactly 0, nothing to compare).
SUB_FRICTION = 40

#: One truth per effect form; the softening scales are small enough for the law to act on this run's deflection.
FORMS = {
    "none": Truth(),
    "friction": Truth(friction=StribeckFriction(Fc=0.02, Fs=0.045, vs=0.02, b=0.005)),
    "backlash": Truth(backlash=CompliantBacklash(half_gap=math.radians(0.8), J_m=3e-4, k_c=60.0, zeta_c=0.2)),
    "softening_duffing": Truth(softening=Softening("duffing", 0.3, 0.002)),
    "softening_exponential": Truth(softening=Softening("exponential", 0.4, 0.0015)),
    "cogging": Truth(cogging=Cogging(amp=0.006, n=12)),
    "delay_off_grid": Truth(delay=0.0035),  # 0.7 Ts: 5.6 sub-steps of h = Ts / 6, rounded to 6
    "gain": Truth(gain=1.12),
    "two_modes": Truth(n_modes=2, xi2=0.012),
    "payload": Truth(delta_mass=0.05),
    "all_but_backlash": Truth(friction=StribeckFriction(), softening=Softening("duffing", 0.3, 0.002),
                              cogging=Cogging(), delay=0.0035, gain=0.88, n_modes=2, xi2=0.03, delta_mass=0.02),
    "two_modes_backlash_cogging": Truth(backlash=CompliantBacklash(), cogging=Cogging(), n_modes=2, xi2=0.03),
    "backlash_friction_cogging": Truth(backlash=CompliantBacklash(), friction=StribeckFriction(), cogging=Cogging()),
    "lugre": Truth(friction=LuGreFriction(Fc=0.02, Fs=0.045, vs=0.02, b=0.005, sigma0=20.0, sigma1=0.05)),
    "lugre_backlash_two_modes": Truth(friction=LuGreFriction(), backlash=CompliantBacklash(), n_modes=2, xi2=0.03),
}


def _run(sim, truth: Truth) -> tuple[np.ndarray, ...]:  # noqa: ANN001
    """A closed loop that reverses the hub (friction through zero speed, backlash across its play): PD on the
    measured angle plus a chirp; the sensors are exact, so the outputs are the true hub angle and tip deflection."""
    def ctl(k: int, th: float, w: float) -> float:
        return 0.05 * (math.radians(10.0) * math.sin(0.08 * k) - th) + 0.02 * math.sin(0.002 * k * k)

    sub = SUB_FRICTION if truth.friction is not None and truth.backlash is None else SUB
    return sim(truth, TS, K, ctl, lambda th, w: (th, w), sub)


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.mark.parametrize("form", list(FORMS))
def test_compiled_path_equals_the_python_reference(form: str) -> None:
    # reason: the kernel performs deriv's floating-point operations in the same order on the same RK4 sub-grid
    # with the same delay line, so the two paths agree to rounding (on this machine: bit for bit); what may
    # differ by an ulp per call is libm (exp, tanh, sin) and the BLAS dot of the two-mode runs (an FMA-accumulated
    # ddot, see SUB_FRICTION), which over 160 closed-loop samples stays below 1e-15 relative (measured),
    # while a wrong term, sign or sub-step moves the outputs by far more (see test_each_form_acts)
    ref = _run(physics._simulate_python, FORMS[form])
    fast = _run(physics._simulate_compiled, FORMS[form])
    for name, a, b in zip(("u", "theta", "w_tip"), fast, ref):
        assert _rel(a, b) <= 1e-12, (form, name)


@pytest.mark.parametrize("form", [f for f in FORMS if f != "none"])
def test_each_form_acts(form: str) -> None:
    # reason: the equality above only checks a form that changes the run; each one moves the outputs of the
    # no-effect arm by more than 1e-2 relative (measured: 0.075 for the second mode, the weakest, to 2.4 for duffing)
    base = _run(physics._simulate_compiled, FORMS["none"])
    run = _run(physics._simulate_compiled, FORMS[form])
    assert max(_rel(run[1], base[1]), _rel(run[2], base[2])) > 1e-2, form


def test_simulate_truth_runs_the_compiled_path() -> None:
    # reason: with numba installed the public entry point must take the fast path (a Python loop would pass
    # every equality test and leave the benchmark slow); seen by swapping the reference out for a failure
    orig = physics._simulate_python

    def fail(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError("pure-Python path taken")

    physics._simulate_python = fail
    try:
        u, _, _ = _run(physics.simulate_truth, FORMS["friction"])
    finally:
        physics._simulate_python = orig
    assert u.shape == (K,) and np.all(np.isfinite(u))  # reason: a full run of K finite commands came back


def test_remembered_modes_are_the_computed_ones_and_not_shared() -> None:
    # reason: arm_modes remembers the root scan per (constants, n_modes); its answer must equal a fresh scan
    # exactly (same computation) and a caller editing the returned arrays must not change the next answer
    tr = Truth(n_modes=2, delta_mass=0.02)
    m1, _ = arm_modes(tr)
    m1.omega[0] = -1.0
    m2, _ = arm_modes(tr)
    k = tr.constants
    fresh = pinned_modes(type(k)(**{**k.__dict__, "Mp": k.Mp + 0.02, "Jp": k.Jp * (k.Mp + 0.02) / k.Mp}), 2)
    np.testing.assert_array_equal(m2.omega, fresh.omega)
    np.testing.assert_array_equal(m2.tip, fresh.tip)


def test_unknown_softening_law_is_refused_by_name() -> None:
    # reason: bad input names the field in both paths
    with pytest.raises(ValueError, match="law"):
        _run(physics._simulate_compiled, Truth(softening=Softening("cubic")))


def test_without_numba_the_reference_runs() -> None:
    # reason: where numba is missing the package must still import and simulate_truth take the pure-Python
    # path; run in a fresh interpreter with numba made unimportable, its outputs equal this process's reference
    import subprocess
    import sys

    code = ("import sys, math, json; sys.modules['numba'] = None\n"
            "from experiments.independent_arm import physics, _kernel\n"
            "assert not _kernel.HAVE_NUMBA and not physics.HAVE_NUMBA\n"
            "tr = physics.Truth(friction=physics.StribeckFriction())\n"
            "ctl = lambda k, th, w: 0.05 * (math.radians(10.0) * math.sin(0.08 * k) - th)\n"
            "u, th, w = physics.simulate_truth(tr, 0.005, 40, ctl, lambda a, b: (a, b), 6)\n"
            "print(json.dumps([float(v) for v in th]))\n")
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(root)})
    assert out.returncode == 0, out.stderr
    tr = Truth(friction=StribeckFriction())
    _, th, _ = physics._simulate_python(tr, 0.005, 40, lambda k, a, b: 0.05 * (math.radians(10.0) * math.sin(0.08 * k) - a),
                                        lambda a, b: (a, b), 6)
    assert np.max(np.abs(np.array(json.loads(out.stdout)) - th)) <= 1e-15 * np.max(np.abs(th))  # same code, same run
