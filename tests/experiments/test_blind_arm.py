"""Physics checks of the blind FE arm (experiments.blind_arm) against independent references."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from experiments.blind_arm.beam import ARM, build_arm
from experiments.blind_arm.sim import Effects, Experiment, Loop, arm_energy_run, simulate


def test_first_frequencies_match_the_thesis() -> None:
    # Thesis Section 4.4: 45.65, 114.47, 266.47 rad/s; 8 cubic elements converge to well below
    # 0.1 % for these three, so 0.2 % leaves room only for the thesis's own rounding.
    w = build_arm().omega
    assert w[0] == 0.0
    np.testing.assert_allclose(w[1:4], [45.65, 114.47, 266.47], rtol=2e-3)


def test_rigid_inertia_is_3_20() -> None:
    # J = J0 + Jp + rho L^3 / 3 + Mp L^2 (thesis (3.20)) from the rigid mode's hub slope.
    a = ARM
    J = a.J0 + a.Jp + a.rho * a.L**3 / 3 + a.Mp * a.L**2
    assert build_arm().J == pytest.approx(J, rel=1e-9)


@pytest.mark.parametrize("J0, beta_L", [(1e3, 1.875104069), (0.0, 3.926602312)])
def test_clamped_and_pinned_free_limits(J0: float, beta_L: float) -> None:
    # Closed forms without payload: clamped-free 1 + cos bL cosh bL = 0, pinned-free tan bL = tanh bL;
    # w = (bL / L)^2 sqrt(EI / rho). Cubic elements: first-mode error ~1e-6, 1e-4 is generous.
    a = replace(ARM, J0=J0, Mp=0.0, Jp=0.0)
    w = build_arm(a).omega
    w_ref = (beta_L / a.L) ** 2 * np.sqrt(a.EI / a.rho)
    flex = w[w > 1.0]
    assert flex[0] == pytest.approx(w_ref, rel=1e-4)


def test_unforced_undamped_energy_is_conserved() -> None:
    # RK4 at h = 0.125 ms on the first three flexural modes (w h <= 0.034): relative energy
    # error per step ~(w h)^6 / 144 ~ 1e-11, over 4000 steps well below 1e-6.
    q0 = np.zeros(build_arm().omega.size)
    q0[1:4] = [2e-3, -1e-3, 5e-4]
    e0, e1 = arm_energy_run(q0, 0.5, 1.25e-4)
    assert e1[0] == pytest.approx(e0[0], rel=1e-6)


def test_pd_loop_static_gain_and_gauge_offset() -> None:
    # A constant torque b added to the PD command: at rest kp (ref - theta) + b = 0, so
    # theta = ref + b / kp, and the arm is undeformed (w = 0, the gauge reads its offset).
    # Averaged over the last second: noise 6e-4 rad / sqrt(200) and the 3.6e-4 rad ADC step
    # (dithered by the noise) leave < 1e-4 rad; tolerance 3e-4 rad on an offset of 0.033 rad.
    loop = Loop(substeps=10)
    exp = Experiment(12.0, ((0.5, 0.2),), 0.0, 0.0, 0.0, seed=3, bias=0.01)
    log = simulate([exp], Effects(gauge_offset=1e-3), loop)[0]
    last = log["t"] > 11.0
    assert np.mean(log["theta"][last]) == pytest.approx(0.2 + 0.01 / loop.kp, abs=3e-4)
    assert np.mean(log["w_tip"][last]) == pytest.approx(1e-3, abs=1e-5)  # gauge noise 2e-5/sqrt(200)
