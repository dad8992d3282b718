"""The two-body backlash candidate (a play behind a large reflected inertia, compliant damped contact)."""

from __future__ import annotations

import math

import numpy as np

from experiments.gap_benchmark import ExperimentConfig, make_experiment
from plants.flexible_arm.gap_library import ArmCandidateLibrary
from plants.flexible_arm.gap_log_data import gap_data_from_log

CFG = ExperimentConfig(duration_s=1.0)


def _setup() -> tuple:
    d = gap_data_from_log(make_experiment("multisine", [], 5, CFG), "ms")
    fam = ArmCandidateLibrary().family(("backlash",))
    return d, fam


def test_two_body_scan_equals_the_numpy_loop() -> None:
    # reason: the compiled kernel runs the numpy loop's recurrence in float64, the sub-steps that stay in one
    # region unrolled into their affine map (rounding only; measured 3.5e-13 of the range over 70 segments of
    # 250 samples of a rattling play, bench_gap_kernels.py); 1e-9 of the scale
    d, fam = _setup()
    th = np.array([math.radians(0.4), math.log10(2e-4), 90.0, 0.3, 1.0])
    assert fam.n_states(th) == fam.n_states(np.array([1e-3, -5.85, 150.0, 0.3, 1.0])) + 2  # shaft angle and rate
    assert not fam.is_linear(th)
    starts = np.array([0, 150, 300])
    rng = np.random.default_rng(2)
    x0 = rng.normal(size=(3, fam.n_states(th))) * fam.state_scale(th)
    Yj, Xj = fam.simulate_segments(th, d, starts, 120, x0, return_state=True)
    Ys, Xs = fam.simulate_segments(th, d, starts, 120, x0, return_state=True, stepped=True)
    assert np.max(np.abs(Yj - Ys)) <= 1e-9 * np.max(np.abs(Ys))
    assert np.max(np.abs(Xj - Xs)) <= 1e-9 * max(1.0, np.max(np.abs(Xs)))


def test_the_angle_sensor_on_either_side_of_the_play() -> None:
    # reason (issue 24, sensor placement): the sensor's side enters the reading only, y = fork + side * p, so the
    # kernel must equal the numpy loop on the arm side too (1e-9 of the scale, as above), the gauge and the end state
    # must not depend on it (the same dynamics: to rounding), and half-way the reading is the two sides' mean; the
    # two sides differ by the play crossed, up to the whole gap (2 x 0.4 deg) but not more
    d, fam = _setup()
    starts = np.array([0, 150, 300])
    th = {s: np.array([math.radians(0.4), math.log10(2e-4), 90.0, 0.3, s]) for s in (0.0, 0.5, 1.0)}
    x0 = np.random.default_rng(2).normal(size=(3, fam.n_states(th[1.0]))) * fam.state_scale(th[1.0])
    out = {s: fam.simulate_segments(t, d, starts, 120, x0, return_state=True) for s, t in th.items()}
    Ys, Xs = fam.simulate_segments(th[0.0], d, starts, 120, x0, return_state=True, stepped=True)
    assert np.max(np.abs(out[0.0][0] - Ys)) <= 1e-9 * np.max(np.abs(Ys))
    for s in (0.0, 0.5):
        assert np.max(np.abs(out[s][0][:, :, 1] - out[1.0][0][:, :, 1])) <= 1e-12 * np.max(np.abs(Ys[:, :, 1]))
        assert np.max(np.abs(out[s][1] - out[1.0][1])) <= 1e-12 * max(1.0, np.max(np.abs(Xs)))
    mean = 0.5 * (out[0.0][0][:, :, 0] + out[1.0][0][:, :, 0])
    assert np.max(np.abs(out[0.5][0][:, :, 0] - mean)) <= 1e-12 * np.max(np.abs(Ys[:, :, 0]))
    seen = np.abs(out[1.0][0][:, :, 0] - out[0.0][0][:, :, 0])
    assert 0.1 * math.radians(0.4) < np.max(seen) <= 2 * math.radians(0.4) * 1.5  # the shaft crossed the play


def test_closed_play_with_a_stiff_contact_is_the_rigid_hub() -> None:
    # reason (independent check): with no play (1e-5 rad) and a stiff, well-damped contact the shaft rides on
    # the fork, and J_m carved out of J0 comes back as the shaft's inertia: the outputs equal the base model's
    # (no backlash, whole J0) up to the contact's compliance and the one-mode truncation (J_m = 3.5 % of J0:
    # measured 0.8 % of the hub-angle and 0.6 % of the deflection range; at J_m = 35 % of J0 the truncated
    # fork differs by 3-8 %, see plants/flexible_arm/gap_backlash.py), bounded here at 2 %
    d, fam = _setup()
    base = ArmCandidateLibrary().family(())
    th = np.array([1e-5, math.log10(2e-5), 250.0, 0.7, 1.0])
    starts = np.array([0])
    x0 = np.zeros((1, fam.n_states(th)))
    Y2 = fam.simulate_segments(th, d, starts, d.K, x0)
    Yb = base.simulate_segments(base.initial, d, starts, d.K, np.zeros((1, base.n_states(base.initial))))
    for c in (0, 1):
        amp = np.max(np.abs(Yb[0, :, c]))
        assert np.max(np.abs(Y2[0, :, c] - Yb[0, :, c])) <= 0.02 * amp, c


def test_region_tables_are_the_unrolled_micro_steps() -> None:
    # reason (independent check): the tables' affine maps must reproduce the shaft's micro-step recurrence,
    # written out here step by step, in the gap and in contact (1e-12 relative: rounding of 8 steps)
    from plants.flexible_arm.gap_kernels import shaft_region_tables

    hm, micro, k, c, kappa = 6.25e-5, 8, 60.0, 0.05, 1.0 / 3e-4 + 40.0
    D, V, F = shaft_region_tables(hm, micro, k, c, kappa)
    rng = np.random.default_rng(4)
    for r in (0, 1):
        kr, cr = (k, c) if r else (0.0, 0.0)
        for _ in range(5):
            d0, v0, g = rng.normal(size=3) * (1e-3, 0.5, 300.0)
            d, v, fs = d0, v0, 0.0
            for m in range(micro):
                z = np.array([d0, v0, g])
                assert abs(D[r, m] @ z - d) <= 1e-12 * max(abs(d), 1e-6), (r, m)
                f = kr * d + cr * v
                fs += f
                v = v + hm * (g - kappa * f)
                d = d + hm * v
            z = np.array([d0, v0, g])
            assert abs(D[r, micro] @ z - d) <= 1e-12 * max(abs(d), 1e-6)
            assert abs(V[r] @ z - v) <= 1e-12 * max(abs(v), 1e-6)
            assert abs(F[r] @ z - fs) <= 1e-12 * max(abs(fs), 1e-9)


def test_region_jumps_equal_micro_steps_on_a_rattling_play() -> None:
    # reason: taking the sub-steps that stay in the gap or in contact by their affine map changes rounding only;
    # a rattling play is chaotic, so the bound is on the range over 0.6 s segments (measured 1.8e-15 here;
    # 3.5e-13 over 70 segments of 0.5 s in bench_gap_kernels.py)
    import plants.flexible_arm.gap_family as ge
    from plants.flexible_arm.gap_backlash import two_body_segments

    d, fam = _setup()
    th = np.array([math.radians(0.8), math.log10(3e-4), 70.0, 0.2, 1.0])
    starts = np.array([0, 100, 200])
    x0 = np.zeros((3, fam.n_states(th)))
    Yj = fam.simulate_segments(th, d, starts, 300, x0)
    try:
        ge.two_body_segments = lambda *a, **kw: two_body_segments(*a, **{**kw, "jump": False})
        Ym = fam.simulate_segments(th, d, starts, 300, x0)
    finally:
        ge.two_body_segments = two_body_segments
    assert np.max(np.abs(Yj - Ym)) <= 1e-9 * np.max(np.abs(Ym))


def test_input_only_play_compiled_equals_python_and_the_rig() -> None:
    # reason: the compiled input-only play runs the Python loop's operations in the same order, so over a
    # reversing torque the transmitted torque and the play agree exactly; and it is the rig's own shaft model:
    # the rig's shaft step (VirtualRig._backlash_step, driven directly on the same 0.2 ms grid, the fork left at
    # rest) gives a potentiometer offset (shaft minus fork) equal to the play at every sample to rounding
    from plants.flexible_arm.effects import Backlash
    from plants.flexible_arm.gap_kernels import input_only_play
    from plants.flexible_arm.rig import VirtualRig

    rng = np.random.default_rng(4)
    af = np.repeat(rng.uniform(-0.2, 0.2, 60), 50)  # torque held over 50 fine steps, reversing at random
    half, Jm, hf, per = math.radians(0.5), 1.41e-6, 2e-4, 10
    tc, pc = input_only_play(af, half, Jm, hf, per)
    f = getattr(input_only_play, "py_func", input_only_play)
    tp, pp = f(af, half, Jm, hf, per)
    assert np.array_equal(tc, tp) and np.array_equal(pc, pp)
    assert np.any(tc == 0.0) and np.any(tc != 0.0) and np.max(np.abs(pc)) == half  # it crossed the play
    rig = VirtualRig(effects=[Backlash(half_gap=half, motor_inertia=Jm)])
    rig.reset(None, np.random.default_rng(0))
    play = []
    for k in range(af.size // per):
        play.append(rig.outputs()[0] - float(rig.theta_row @ rig.state()))
        for i in range(per):
            rig._tau_in = af[k * per + i]
            rig._backlash_step(hf)
    np.testing.assert_allclose(play, pc, rtol=0, atol=1e-12)


def _friction_and_play(tau_c: float = 0.01, tau_s: float = 0.03, viscous: float = 0.002) -> tuple:
    d = gap_data_from_log(make_experiment("multisine", [], 5, CFG), "ms")
    fam = ArmCandidateLibrary().family(("friction", "backlash"))
    th = np.array([tau_c, tau_s, viscous, 0.05, 0.0, 0.0, math.radians(0.4), math.log10(2e-4), 90.0, 0.3, 1.0])
    return d, fam, th


def test_friction_on_the_shaft_compiled_equals_the_numpy_loop() -> None:
    # reason (issue 24, a play behind a reflected inertia beside friction): with friction the two bodies stay two
    # (friction on the shaft, the motor side of the play, as in the independent arm), and the compiled kernel runs
    # the numpy loop's micro-steps with the same implicit stick (measured 1e-15 of the range); 1e-9 of the scale
    d, fam, th = _friction_and_play()
    assert fam.n_states(th) == ArmCandidateLibrary().family(("friction",)).n_states(th[:6]) + 2
    starts = np.array([0, 150, 300])
    x0 = np.random.default_rng(2).normal(size=(3, fam.n_states(th))) * fam.state_scale(th)
    Yj, Xj = fam.simulate_segments(th, d, starts, 120, x0, return_state=True)
    Ys, Xs = fam.simulate_segments(th, d, starts, 120, x0, return_state=True, stepped=True)
    assert np.max(np.abs(Yj - Ys)) <= 1e-9 * np.max(np.abs(Ys))
    assert np.max(np.abs(Xj - Xs)) <= 1e-9 * max(1.0, np.max(np.abs(Xs)))


def test_friction_free_shaft_is_the_two_body_play_alone() -> None:
    # reason: with no Coulomb, breakaway or viscous torque the shaft's friction step is the frictionless
    # semi-implicit Euler step rearranged (w* - w_hub' = v + hm (drive / J_m - a_fork)): the same outputs as the
    # backlash alone to rounding (measured 1.1e-15 of the range); 1e-12
    d, fam, th = _friction_and_play(0.0, 0.0, 0.0)
    starts = np.array([0, 150, 300])
    x0 = np.random.default_rng(3).normal(size=(3, fam.n_states(th))) * fam.state_scale(th)
    Y = fam.simulate_segments(th, d, starts, 120, x0)
    Y1 = ArmCandidateLibrary().family(("backlash",)).simulate_segments(th[6:], d, starts, 120, x0)
    assert np.max(np.abs(Y - Y1)) <= 1e-12 * np.max(np.abs(Y1))


def test_a_shaft_held_by_its_breakaway_torque_keeps_its_angle_while_the_fork_swings() -> None:
    # reason (the stick, independently of the kernels' equality): a breakaway torque (2 N m) above every torque on
    # the shaft (a 0.05 N m drive, the contact's k d < 0.1 N m) holds it: its absolute angle, fork + p (the motor-side
    # reading), stays where it started while the fork swings on its deflected mode; both backends. What moves is the
    # fork's ZOH step against the shaft's micro-stepped tracking of the fork's rate (second order in the 62.5 us
    # micro-step): measured 0.26 % of the fork's hub swing (0.021 rad; without friction the shaft swings 0.36 rad),
    # bounded at 1 %
    from plants.flexible_arm.gap_backlash import two_body_segments

    d, fam, th = _friction_and_play()
    c = fam._config(th)
    x0 = np.zeros((1, c.n + 2))
    x0[0, 1] = 2e-3  # the first mode deflected
    x0[0, c.n] = 0.5 * math.radians(0.4)  # the shaft inside the gap
    tau_sub = np.full((400, 10), 0.05)
    for backend in ("numba", "numpy"):
        Y, _ = two_body_segments(c.A, c.B.reshape(-1), c.th_row, c.wg_row, c.vel_row, tau_sub, 10, d.Ts / 10,
                                 c.backlash, np.array([0]), 300, x0, backend=backend, side=1.0,
                                 friction=(1.0, 2.0, 0.05))
        Yf, _ = two_body_segments(c.A, c.B.reshape(-1), c.th_row, c.wg_row, c.vel_row, tau_sub, 10, d.Ts / 10,
                                  c.backlash, np.array([0]), 300, x0, backend=backend, side=0.0,
                                  friction=(1.0, 2.0, 0.05))
        fork_swing = np.ptp(Yf[0, :, 0])
        assert fork_swing > 1e-4  # the fork moves (its hub angle, read on the arm side)
        assert np.ptp(Y[0, :, 0]) <= 0.01 * fork_swing  # the shaft does not
        assert np.ptp(Y[0, :, 1]) > 1e-4  # the gauge swings
