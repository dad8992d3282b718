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
    th = np.array([math.radians(0.4), math.log10(2e-4), 90.0, 0.3])
    assert fam.n_states(th) == fam.n_states(np.array([1e-3, -5.85, 150.0, 0.3])) + 2  # shaft angle and rate
    assert not fam.is_linear(th)
    starts = np.array([0, 150, 300])
    rng = np.random.default_rng(2)
    x0 = rng.normal(size=(3, fam.n_states(th))) * fam.state_scale(th)
    Yj, Xj = fam.simulate_segments(th, d, starts, 120, x0, return_state=True)
    Ys, Xs = fam.simulate_segments(th, d, starts, 120, x0, return_state=True, stepped=True)
    assert np.max(np.abs(Yj - Ys)) <= 1e-9 * np.max(np.abs(Ys))
    assert np.max(np.abs(Xj - Xs)) <= 1e-9 * max(1.0, np.max(np.abs(Xs)))


def test_closed_play_with_a_stiff_contact_is_the_rigid_hub() -> None:
    # reason (independent check): with no play (1e-5 rad) and a stiff, well-damped contact the shaft rides on
    # the fork, and J_m carved out of J0 comes back as the shaft's inertia: the outputs equal the base model's
    # (no backlash, whole J0) up to the contact's compliance and the one-mode truncation (J_m = 3.5 % of J0:
    # measured 0.8 % of the hub-angle and 0.6 % of the deflection range; at J_m = 35 % of J0 the truncated
    # fork differs by 3-8 %, see plants/flexible_arm/gap_backlash.py), bounded here at 2 %
    d, fam = _setup()
    base = ArmCandidateLibrary().family(())
    th = np.array([1e-5, math.log10(2e-5), 250.0, 0.7])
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
    th = np.array([math.radians(0.8), math.log10(3e-4), 70.0, 0.2])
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
