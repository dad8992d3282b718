"""The independent generator's extended forms (issue 24): each is what it says, checked against closed forms on
records generated here (no diagnosis: these are fast)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from experiments.gap_independent import (
    DEFAULT_NOISE_FORMS,
    NOISE_FORMS,
    SUBSTEP_S,
    independent_cases,
    independent_logs,
    independent_truth,
)
from experiments.gap_independent_extended import BACKLASH_SIDES, case_configuration, extended_cases
from experiments.independent_arm.beam import ArmConstants
from experiments.independent_arm.experiments import (
    DOUBLET_HALF_S,
    MULTISINE_LINES,
    TELEGRAPH_RATE,
    Excitation,
    SensorConfig,
    _dither,
    _doublets,
    _Sensors,
    pd_at_rate,
)
from experiments.independent_arm.physics import (
    CompliantBacklash,
    GaugeLag,
    SensorOffset,
    Truth,
    arm_modes,
    simulate_truth,
)

POT_DEG_PER_V = 68.1027
GAUGE_MM_PER_V = 7.506


def _at_rest(cfg: SensorConfig, n: int, seed: int = 0, Ts: float = 0.005, **kw: object) -> np.ndarray:
    """``n`` readings (theta [rad], w [m]) of the sensors with the arm at rest at 0.3 rad, 0 m."""
    s = _Sensors(cfg, np.random.default_rng(seed), None, Ts, **kw)  # type: ignore[arg-type]
    return np.array([s(0.3, 0.0) for _ in range(n)])


def _acf(x: np.ndarray, lag: int) -> float:
    x = x - x.mean()
    return float(x[lag:] @ x[:-lag] / (x @ x))


@pytest.mark.parametrize("name,phi", [("ar3", 0.3), ("ar6", 0.6), ("ar9", 0.9), ("ar7_both", 0.7)])
def test_first_order_coloured_noise_has_its_ar_coefficient(name: str, phi: float) -> None:
    # reason: white plus AR(1) noise has autocorrelation rho_k = c phi^k (k >= 1, c the coloured share of the
    # variance), so rho_2 / rho_1 estimates phi whatever the white part; 40000 samples at rest put the estimate's sd
    # near 0.02 (0.03 at phi = 0.3, where rho_2 is small), so 0.08 is over 2.5 sd. The share c itself is checked too:
    # 6 mV coloured beside 2 mV white on the hub angle is 0.9 of the variance (ar7_both: 4 mV, 0.8; on the gauge too)
    cfg = SensorConfig(**NOISE_FORMS[name])
    y = _at_rest(cfg, 40000, seed=1)
    for ch in ((0, 1) if name == "ar7_both" else (0,)):
        r1, r2 = _acf(y[:, ch], 1), _acf(y[:, ch], 2)
        assert r2 / r1 == pytest.approx(phi, abs=0.08), ch
        col = cfg.coloured_V if ch == 0 or cfg.coloured_gauge_V is None else cfg.coloured_gauge_V
        share = col ** 2 / (col ** 2 + cfg.white_V ** 2)
        assert r1 / phi == pytest.approx(share, abs=0.05), ch


def test_encoder_and_coarse_converter_put_readings_on_their_grids() -> None:
    # reason: the encoder form reads the hub angle in counts of 2 pi / 4096 rad with no analog noise (at rest the
    # reading never moves); the 12-bit form reads the gauge in steps of 20 V / 4096 = 4.88 mV, i.e. 36.7 um
    enc = _at_rest(SensorConfig(**NOISE_FORMS["encoder"]), 2000)
    step = 2 * math.pi / 4096
    assert np.max(np.abs(enc[:, 0] / step - np.round(enc[:, 0] / step))) < 1e-9
    assert np.ptp(enc[:, 0]) == 0.0 and enc[0, 0] == pytest.approx(0.3, abs=step / 2)
    adc = _at_rest(SensorConfig(**NOISE_FORMS["adc12"]), 2000)
    lsb_mm = 20.0 / 4096 * GAUGE_MM_PER_V
    v = 1e3 * adc[:, 1] / lsb_mm
    assert np.max(np.abs(v - np.round(v))) < 1e-6
    assert 0 < np.ptp(adc[:, 1]) <= 6 * 1e-3 * lsb_mm  # 2 mV of noise spans a few 4.9 mV steps, not one


@pytest.mark.parametrize("name,rate", [("mains", 200.0), ("mains60", 200.0), ("mains", 500.0)])
def test_mains_pickup_is_a_line_in_the_periodogram(name: str, rate: float) -> None:
    # reason: 1.5 mV of hum beside 2 mV of broadband noise over 20 s: the periodogram's largest bin is the mains
    # frequency (to a bin, 0.05 Hz), on both channels, standing over the median bin by far (expected ratio about
    # N A^2 / (4 sigma^2) / ln 2 = 1e3 at 4000 samples; 50 is the bound)
    cfg = SensorConfig(**NOISE_FORMS[name])
    n = int(20 * rate)
    y = _at_rest(cfg, n, seed=2, Ts=1.0 / rate)
    f = np.fft.rfftfreq(n, 1.0 / rate)
    for ch in (0, 1):
        p = np.abs(np.fft.rfft(y[:, ch] - y[:, ch].mean())) ** 2
        k = int(np.argmax(p[1:])) + 1
        assert f[k] == pytest.approx(cfg.mains_hz, abs=0.05), ch
        assert p[k] > 50 * np.median(p[1:]), ch


def test_the_sensor_on_either_side_of_the_play_reads_its_own_angle() -> None:
    # reason: the same open-loop torque drives two arms that differ only in where the angle sensor sits; the
    # motor-side reading is the motor's angle and the arm-side one the load's, so their difference is the shaft's
    # place in the play: within +-half_gap (plus the contact's penetration: at 3e4 N m/rad an impact at the
    # 0.7 rad/s these torques reach goes v sqrt(J_m / k_c) = 5e-5 rad deep, 1e-4 bounds it) and reaching across
    # most of it at each torque reversal; the gauge reads the same beam
    half = math.radians(0.5)
    u = lambda k, a, b: 0.03 * math.sin(2 * math.pi * 1.5 * k * 0.005)  # noqa: E731
    ident = lambda a, b: (a, b)  # noqa: E731
    reads = {}
    for side in ("motor", "arm"):
        tr = Truth(backlash=CompliantBacklash(half_gap=half, J_m=1.5e-4, k_c=3e4, zeta_c=0.3, sensor=side))
        reads[side] = simulate_truth(tr, 0.005, 400, u, ident, substeps=200)
    diff = reads["motor"][1] - reads["arm"][1]
    assert np.max(np.abs(diff)) <= half + 1e-4
    assert np.max(diff) >= 0.9 * half and np.min(diff) <= -0.9 * half
    assert np.array_equal(reads["motor"][2], reads["arm"][2])
    with pytest.raises(ValueError, match="^sensor"):
        CompliantBacklash(sensor="gearbox")


def test_the_backlash_cases_record_their_side_and_gap() -> None:
    # reason: a test of the diagnosis compares its gap estimate with the truth (within 30 %): the case configuration
    # names the side and the whole gap, twice the half gap (1.0 deg here)
    by_name = {c.name: c for c in extended_cases()}
    for side in BACKLASH_SIDES:
        c = next(c for n, c in by_name.items() if n.startswith(f"ind:backlash/{side}/"))
        conf = case_configuration(c.effect, c.params)
        assert conf["backlash_sensor_side"] == BACKLASH_SIDES[side]["sensor"]
        assert conf["backlash_gap_rad"] == pytest.approx(math.radians(1.0), rel=1e-12)
        assert independent_truth(c.effect, c.params).backlash.sensor == conf["backlash_sensor_side"]


@pytest.mark.parametrize("rate", [100.0, 500.0, 1000.0])
def test_logs_at_other_rates_have_their_rate_and_length(rate: float) -> None:
    # reason: the log generator is parameterised by its rate: K = duration x rate samples spaced 1 / rate, the
    # sidecar says so, the derivative filter keeps its 14 ms time constant (pole 0.7 per 5 ms) and the integrator
    # its 62.5 us sub-step
    dur = {"pd_steps_up": 0.5, "pd_steps_large": 0.4, "pd_hold_a": 0.3, "pd_hold_b": 0.2}
    train, test, _ = independent_logs(None, {"log": {"rate_hz": rate, "dither": "multisine"}}, 11, durations=dur)
    for d in train + test:
        assert d.t.size == int(round(dur[d.name] * rate))
        assert np.allclose(np.diff(d.t), 1.0 / rate, rtol=1e-9)
        assert d.metadata["Ts"] == pytest.approx(1.0 / rate) and d.metadata["excitation"]["dither"] == "multisine"
    pd = pd_at_rate(rate, 1.0, SUBSTEP_S)
    assert (1 - pd.d_filter) ** (0.005 / pd.Ts) == pytest.approx(0.7, rel=1e-12)
    assert pd.Ts / pd.substeps == pytest.approx(SUBSTEP_S, rel=1e-12)


def test_dithers_are_what_they_say() -> None:
    # reason: over the band 0.5-30 Hz at amplitude a: the multisine's spectrum is its 12 lines (each bin at a line
    # frequency holds its share; the lines carry > 95 % of the power within the two bins next to them) at the
    # chirp's rms a / sqrt 2; the telegraph takes only +-a / sqrt 2 and switches at 20 /s: sampled every Ts, two
    # samples differ with probability (1 - exp(-2 rate Ts)) / 2 (an odd number of switches between them), 18.1 /s
    # (40000 samples: sd 0.29 /s, so +-5 % is 3 sd); no dither is zero
    a, T, Ts = 0.01, 200.0, 0.005
    t = np.arange(int(T / Ts)) * Ts
    rng = np.random.default_rng(5)
    d_ms = _dither(Excitation("multisine"), a, 0.5, 30.0, T, rng)
    ms = np.array([d_ms(x) for x in t])
    assert np.sqrt(np.mean(ms ** 2)) == pytest.approx(a / math.sqrt(2), rel=0.03)
    p = np.abs(np.fft.rfft(ms)) ** 2
    f = np.fft.rfftfreq(t.size, Ts)
    near = np.zeros(f.size, bool)
    for fl in np.geomspace(0.5, 30.0, MULTISINE_LINES):
        k = int(np.argmin(np.abs(f - fl)))
        near[max(k - 2, 0):k + 3] = True
    assert p[near].sum() > 0.95 * p.sum()
    d_tg = _dither(Excitation("telegraph"), a, 0.5, 30.0, T, rng)
    tg = np.array([d_tg(x) for x in t])
    assert np.allclose(np.abs(tg), a / math.sqrt(2))
    seen = (1 - math.exp(-2 * TELEGRAPH_RATE * Ts)) / 2 / Ts
    assert np.count_nonzero(np.diff(np.sign(tg))) / T == pytest.approx(seen, rel=0.05)
    d_no = _dither(Excitation("none"), a, 0.5, 30.0, T, rng)
    assert all(d_no(x) == 0.0 for x in t[:1000])
    with pytest.raises(ValueError, match="^dither"):
        Excitation("prbs")


def test_an_open_loop_doublet_moves_the_rigid_arm_by_its_step() -> None:
    # reason: open loop, a step of 0.2 rad is a sin^2 doublet of area-moment A T^2 / (2 J) = 0.2 rad on the rigid
    # inertia J (3.20); after it the hub rests at the step, but for the flexural mode's ringing (its hub slope
    # times the mode, about 0.5 % of the step: the 0.6 s halves are four periods) and the step's -0.5 % for
    # the damping's drag; 1.5 % bounds both
    ff = _doublets([(0.1, 0.2)])
    K = int((0.1 + 2 * DOUBLET_HALF_S + 1.0) / 0.005)
    _, th, _ = simulate_truth(Truth(), 0.005, K, lambda k, a, b: ff(k * 0.005), lambda a, b: (a, b), substeps=10)
    after = th[int((0.1 + 2 * DOUBLET_HALF_S) / 0.005):]
    assert np.mean(after) == pytest.approx(0.2, rel=0.015)
    assert arm_modes(Truth())[0].J == pytest.approx(ArmConstants().J_total, rel=1e-12)
    assert max(abs(ff(x)) for x in np.linspace(0, 2, 400)) == pytest.approx(2 * 0.2 * ArmConstants().J_total
                                                                           / DOUBLET_HALF_S ** 2, rel=1e-3)


def test_gauge_lag_is_a_first_order_low_pass_and_offsets_shift_the_zero() -> None:
    # reason: a 12 Hz first-order amplifier reads a 7.3 Hz deflection at 1 / sqrt(1 + (7.3 / 12)^2) = 0.854 of its
    # amplitude, atan(7.3 / 12) = 31.3 deg late (fitted by least squares to 2 s at 1 kHz, noise off; the converter's
    # half step is 1e-4 of the amplitude); the offsets move the readings at rest by pot_V x 68.1 deg/V and
    # gauge_V x 7.506 mm/V (to a converter step)
    quiet = SensorConfig(white_V=0.0, coloured_V=0.0)
    Ts, f, A = 0.001, 7.3, 0.01
    s = _Sensors(quiet, np.random.default_rng(0), None, Ts, lag=GaugeLag(12.0))
    t = np.arange(2000) * Ts
    w = np.array([s(0.0, A * math.sin(2 * math.pi * f * x))[1] for x in t])
    X = np.column_stack([np.sin(2 * math.pi * f * t), np.cos(2 * math.pi * f * t)])[500:]
    c = np.linalg.lstsq(X, w[500:], rcond=None)[0]
    assert math.hypot(*c) / A == pytest.approx(1 / math.sqrt(1 + (f / 12.0) ** 2), rel=0.005)
    assert math.degrees(math.atan2(-c[1], c[0])) == pytest.approx(math.degrees(math.atan(f / 12.0)), abs=0.3)
    off = _Sensors(quiet, np.random.default_rng(0), None, 0.005, offset=SensorOffset(pot_V=7.3e-3, gauge_V=-0.2))
    ref = _Sensors(quiet, np.random.default_rng(0), None, 0.005)
    (th1, w1), (th0, w0) = off(0.3, 0.0), ref(0.3, 0.0)
    assert math.degrees(th1 - th0) == pytest.approx(7.3e-3 * POT_DEG_PER_V, abs=0.021)  # a 16-bit step: 0.0208 deg
    assert 1e3 * (w1 - w0) == pytest.approx(-0.2 * GAUGE_MM_PER_V, abs=0.0023)


def test_pairs_hold_both_effects_and_the_sets_are_as_specified() -> None:
    # reason: a pair's truth carries both effects (and its logs' sidecars both ids); the extended set holds 40-60
    # cases of every kind with unique names and seeds; the default set is unchanged (62 cases, no log or new noise
    # settings: its logs are bit-identical to before the extension, checked when it was made)
    tr = independent_truth("friction+time_delay", {"friction": {"Fc": 0.01, "Fs": 0.03, "vs": 0.05, "b": 0.002},
                                                   "time_delay": {"delay": 0.0085}})
    assert tr.friction is not None and tr.delay == 0.0085 and tr.backlash is None
    with pytest.raises(ValueError, match="^params"):
        independent_truth("friction+time_delay", {"friction": {}})
    ext = extended_cases()
    assert 40 <= len(ext) <= 60
    assert len({c.name for c in ext}) == len(ext) == len({c.seed for c in ext})
    assert {c.kind for c in ext} == {"effect", "none", "pair", "withheld"}
    for c in ext:
        if c.kind == "pair":
            a, b = c.effect.split("+")
            assert c.expected == c.effect and set(c.params) >= {a, b}
    assert {c.name.split("/")[1] for c in ext if c.kind == "none"} >= set(NOISE_FORMS)
    default = independent_cases()
    assert len(default) == 62 and not any("log" in c.params for c in default)
    assert {c.params["sensors"] and c.name.split("/")[1] for c in default if "sensors" in c.params} == set(DEFAULT_NOISE_FORMS)
    pair = next(c for c in ext if c.kind == "pair")
    train, _, _ = independent_logs(pair.effect, pair.params, pair.seed, durations={s: 0.1 for s in
                                                                                   ("pd_steps_up", "pd_steps_large",
                                                                                    "pd_hold_a", "pd_hold_b")})
    assert train[0].metadata["effects"] == pair.effect.split("+")


def test_the_set_drawn_again_keeps_each_case_and_draws_new_noise() -> None:
    # reason: --draws checks a result on draws it was not tuned on, so each drawn case must be the set's case in
    # everything but its seed index: same effects, expected verdict, kind and log configuration, a name ending /sK
    # and the seed of that name (the CRC-32, as every case's), unique over the set; a case's own index gives the set's
    # case itself; the logs of two draws hold the same experiment under other noise (a draw that reused the noise
    # would show identical readings); bad indices name the argument
    import zlib

    from smpc.errors import ValidationError

    ext = extended_cases()
    drawn = extended_cases([4, 5])
    assert len(drawn) == 2 * len(ext)
    assert len({c.name for c in drawn}) == len(drawn) == len({c.seed for c in drawn})
    for c, (d4, d5) in zip(ext, zip(drawn[0::2], drawn[1::2])):
        stem = c.name.rpartition("/s")[0]
        for d, k in ((d4, 4), (d5, 5)):
            assert d.name == f"{stem}/s{k}" and d.seed == zlib.crc32(d.name.encode()) % 1_000_000_000
            assert (d.effect, d.params, d.expected, d.kind, d.library) == (c.effect, c.params, c.expected, c.kind,
                                                                          c.library)
    own = next(c for c in ext if c.name.endswith("/s2"))
    assert own in extended_cases([2])
    short = {s: 0.2 for s in ("pd_steps_up", "pd_steps_large", "pd_hold_a", "pd_hold_b")}
    pair = next(c for c in drawn if c.kind == "pair")
    a = independent_logs(pair.effect, pair.params, pair.seed, durations=short)[0][0]
    b = independent_logs(pair.effect, pair.params, drawn[drawn.index(pair) + 1].seed, durations=short)[0][0]
    assert a.y.shape == b.y.shape and a.Ts == b.Ts
    assert not np.array_equal(a.y, b.y)
    for bad in ([], [0], [2, 2], [1.5]):
        with pytest.raises(ValidationError, match="^draws"):
            extended_cases(bad)


def test_cases_are_selected_by_name() -> None:
    # reason: --cases takes shell patterns (commas join them) and names the option when nothing matches
    from experiments.gap_benchmark import select_cases
    from smpc.errors import ValidationError

    ext = extended_cases()
    pairs = select_cases(ext, "ind:pair:*")
    assert pairs and all(c.kind == "pair" for c in pairs)
    two = select_cases(ext, "ind:pair:friction+time_delay/*/s1, ind:none/encoder/*")
    assert [c.name for c in two] == ["ind:none/encoder/200hz-chirp/s2", "ind:pair:friction+time_delay/m0+m1/200hz-chirp/s1"]
    with pytest.raises(ValidationError, match="--cases"):
        select_cases(ext, "nothing*")


def test_a_pair_is_right_only_with_both_effects_and_nothing_else() -> None:
    # reason (issue 24): the pair's right answer is both names accepted and nothing else; one of them, or both with a
    # third, is not right; a single-effect case keeps its rule (the verdict is the effect)
    from experiments.gap_benchmark import verdict_is_right

    pair = next(c for c in extended_cases() if c.name.startswith("ind:pair:friction+time_delay/"))
    assert verdict_is_right(pair, "friction", ("friction", "time_delay"))
    assert verdict_is_right(pair, "time_delay", ("time_delay", "friction"))
    assert not verdict_is_right(pair, "friction", ("friction",))
    assert not verdict_is_right(pair, "friction", ("friction", "time_delay", "torque_gain"))
    assert not verdict_is_right(pair, "unexplained", ("friction", "time_delay"))
    single = next(c for c in extended_cases() if c.kind == "effect")
    assert verdict_is_right(single, single.expected, (single.expected,))
    assert not verdict_is_right(single, "none", ())


def test_other_controllers_do_what_they_are_for() -> None:
    # reason (issue 24, other controllers): under Coulomb and breakaway friction (0.01 / 0.03 N m) the PD law leaves
    # the hub stuck short of a step (0.03 / Kp = 0.6 rad of dead band; measured 13-15 deg after 5-30 s) and the
    # integral pushes it through (measured 0.01-1.3 deg after 15 s; a quarter of PD's bounds it); the strain-rate
    # feedback damps the first mode: on a chirp-dithered hold the tip's rms deflection 1.68 -> 1.25 mm (0.85 bounds
    # the ratio); the PD law itself is the one the default set always used (its logs are bit-identical to before,
    # checked when the laws were added); an unknown law is refused by name
    from experiments.independent_arm.experiments import PDConfig, make_independent_log

    stuck = independent_truth("friction", {"Fc": 0.01, "Fs": 0.03, "vs": 0.05, "b": 0.002})
    err = {}
    for c in ("pd", "pid"):
        log = make_independent_log("pd_hold_a", stuck, 5, PDConfig(duration_s=20.0, substeps=20),
                                   excitation=Excitation("none", controller=c))
        err[c] = float(np.max(np.abs(log.ref - log.theta)[3000:]))
        assert log.metadata["controller"].startswith("PID" if c == "pid" else "PD Kp")
    assert err["pd"] > math.radians(10.0) and err["pid"] < 0.25 * err["pd"]
    rms = {}
    for c in ("pd", "pd_tip"):
        log = make_independent_log("pd_hold_a", independent_truth(None, {}), 5, PDConfig(duration_s=10.0, substeps=80),
                                   excitation=Excitation("chirp", controller=c))
        rms[c] = float(np.sqrt(np.mean(log.w_tip[200:] ** 2)))
    assert rms["pd_tip"] < 0.85 * rms["pd"]
    with pytest.raises(ValueError, match="^controller"):
        Excitation(controller="lqr")
    assert case_configuration(None, {"log": {"controller": "pid"}})["controller"] == "pid"


def test_an_extra_effect_beside_a_right_verdict_is_a_wrong_effect() -> None:
    # reason (issue 24, never a wrong effect): a single-effect log whose answer accepts a second effect beside the
    # right verdict names an effect the logs do not hold; a pair must name both and nothing else; a no-effect log
    # none at all; unexplained / none / inconclusive name nothing
    from experiments.gap_benchmark import _names_wrong_effect, _wrong_extra

    def r(kind: str, expected: str, verdict: str, accepted: list[str], correct: bool) -> dict:
        return {"kind": kind, "expected": expected, "verdict": verdict, "accepted": accepted, "correct": correct}

    extra = r("effect", "friction", "friction", ["friction", "torsional_mode"], True)
    assert _names_wrong_effect(extra) and _wrong_extra(extra)
    assert not _names_wrong_effect(r("effect", "friction", "friction", ["friction"], True))
    assert not _names_wrong_effect(r("effect", "friction", "unexplained", [], False))
    assert _names_wrong_effect(r("effect", "friction", "backlash", ["backlash"], False))
    assert not _wrong_extra(r("effect", "friction", "backlash", ["backlash"], False))
    assert not _names_wrong_effect(r("pair", "friction+time_delay", "friction", ["friction", "time_delay"], True))
    assert _names_wrong_effect(r("pair", "friction+time_delay", "friction", ["friction", "backlash"], False))
    assert _names_wrong_effect(r("none", "none", "none", ["cable_spring"], False))
    assert not _names_wrong_effect(r("withheld", "unexplained", "unexplained", [], True))
