"""Settings of a gap diagnosis (:class:`GapConfig`) and the gap metric's definition (:data:`METRIC`)."""

from __future__ import annotations

from dataclasses import dataclass

from smpc.errors import ValidationError

__all__ = ['METRIC', 'GapConfig']


METRIC = ("mean squared multiple-shooting prediction residual on the held-out logs, each channel in units of its "
          "noise floor (1 = noise floor; segment states re-estimated by least squares)")


@dataclass(frozen=True)
class GapConfig:
    """Settings of a diagnosis.

    Attributes
    ----------
    segment_s : float
        Multiple-shooting segment length [s].
    alpha : float
        Level of the corrected localisation tests.
    correction : {"holm", "bh"}
        Multiple-comparison correction (Holm: family-wise; BH: false-discovery rate).
    margin : float
        Minimum ratio to the noise floor for a floor-based flag.
    min_closure : float
        Share of the gap down to the noise floor an effect must close to be the verdict. 0.9: an effect that
        leaves more than a tenth of the excess unexplained is at most part of the cause, and naming it would
        mislead; the ranking still lists it. (Set after the first benchmark run, where correct verdicts closed
        >= 0.93 and wrong ones on library-withheld logs 0.61-0.87; checked on a second run with fresh seeds.)
    channel_min_excess : float
        Held-out excess over the floor (mean squared normalised residual, floor units) of a flagged channel
        above which the verdict must be able to act on that channel. 0.1: the benchmark's library-withheld
        second-mode logs leave 0.2-0.3 on the hub angle, which a gauge-only torsional mode cannot touch
        (it closes -8 % to +9 % of it); logs of a true torsional mode have at most 0.03 there. A channel
        out of reach whose excess the fitted effect closes by ``min_closure`` anyway counts as reached: the
        base's segment states, fitted to every channel, spread a misread gauge into the hub angle (the rig
        benchmark's gauge nonlinearity: hub-angle excess closed 99 % by the gauge-only candidate).
    add_closure : float
        Share of the *remaining* gap a further effect must close to be added by forward selection.
    confound_tol : float
        Two accepted candidates are confounded when their held-out gaps differ by less than this share of the
        best's remaining excess over the floor (plus 0.1 % of the initial excess).
    improve_fraction : float
        Reduction of a flagged item's excess energy that counts as improving it.
    max_effects : int
        Forward selection stops after this many effects.
    screen_top : int
        Candidates tried at each later selection step: the best by their starts' training cost beside the current
        fit (:func:`smpc.gap.several.screen_additions`), then, where those are fewer, by single-effect held-out gap.
    screen_singles : int
        Further candidates tried at each later selection step where none of the ``screen_top`` passes: the best
        single effects (by held-out gap alone) that the held-fixed screen does not have. Beside a nonsmooth
        current effect (stick-slip friction) every start of the right addition may raise the screen's cost with
        the current effect held (its fitted values compensated the missing effect), while the joint fit from it
        reaches the floor (:func:`smpc.gap.several._screened`). Only single effects whose complement share could
        pass take a slot (:func:`smpc.gap.several._share_caps`). 1 finds the extended set's torque gain of 1.12
        beside friction (with the cap, the cable spring, whose cap is 0.056, no longer takes the slot), which,
        judged on its own side of neutral (:func:`smpc.gap.several._own_side_single`), is named. Its cost, measured
        on the speed benchmark's friction log: the torque gain fitted beside friction in the second round (it fails
        there), selection 6.3 -> 20.4 s. 0: singles only where the screen returns fewer than ``screen_top`` (the
        rule before).
    addition_starts : int
        Starts an addition is fitted from at a selection step, one fit each, in the screen's order (its grid
        beside the current fit, the current model itself left out) until a fit passes the selection's tests: on a
        nonsmooth joint cost the start the screen ranks best need not lead to the joint optimum (the extended set's
        payload + friction log: from the screen's best, -0.03 kg, the pair's fit raises the held-out gap; from its
        second, +0.03 kg, it closes 56 % of what friction leaves at its horizon). 1: each fit costs 5-20 s there.
    nonlinear_steps : int
        Gauss-Newton steps of the segment-state fit on nonlinear candidates. 5: with 2, the segment states of
        a stick-slip friction model had not converged on logs with large stiction (tau_s = 0.065 N m), and the
        held-out gap of the right, well-fitted friction model stayed at 78-87 % closure (three friction cases of
        the benchmark's two seed sets went to ``unexplained``); with 5 they close 99.5-100 %.
    material_excess : float
        Held-out excess over the floor (floor units) some channel must reach for the gap to be material;
        below it the verdict is ``none`` whatever a localisation test says (its findings become remarks).
        0.15: the independent benchmark's no-effect logs, with slightly coloured sensor noise the
        model-free floor sees only in part, sit at 0.00-0.10; the smallest effect of either benchmark
        leaves 0.8 (a 7 % gauge-scale error), or, pooled over both channels, 0.38 (the independent arm's
        gauge 4 % more sensitive on one side, ``sensor_nonlinearity`` m0/s3).
    item_closure : float
        Share of each materially flagged band, regime and channel a smooth model that does not reach the
        floor must close to be the right effect in a slightly wrong form (``form_mismatch``).
    partial_closure : float
        A nonsmooth effect (stick-slip friction, backlash) closing at least this share but less than
        ``min_closure`` is the verdict with ``form_mismatch`` when it passes the same physical tests
        (closure of at least this share on each held-out experiment). 0.8: the independent
        benchmark's backlash with a progressive contact, fitted by the linear contact at the right gap,
        inertia and damping, closed 81-88 %; the rig benchmark's wrong verdicts on library-withheld logs
        closed 61-87 % but with smooth effects, which this does not apply to.
    bound_tol : float
        A fitted physical parameter within this share of its range of a bound (other than its neutral
        value) counts as at the bound.
    max_nfev : int
        Least-squares evaluations per start.
    n_starts : int
        Starts (best by initial cost) refined by least squares.
    noise_std : tuple of float or None
        Noise floor per channel [output units]; ``None``: estimated from each log.
    horizon_halvings : int
        A nonsmooth best candidate that closes less than ``min_closure`` and is chaotic on the held-out logs
        (:func:`smpc.gap.horizon.predictability_horizons`: a displacement of ``horizon_eps`` of its state scale
        reaches the noise floor within a segment) is judged again, with the base, on segments halved until they
        are no longer than its shortest horizon, at most this many times (3: 0.5 s -> 62.5 ms); 0 disables it.
        Measured on the independent benchmark's 0.8 deg play behind 3e-4 kg m^2: the true model (its own
        contact law and parameters) closes 100 % of the held-out gap, but 5 % off in the gap and 20 % in the
        contact frequency close 63 % over 0.5 s segments, 91 % over 0.25 s and 98 % over 0.1 s.
    horizon_eps : float
        The displacement of the predictability test, relative to the state scale.
    rank_without_gap : bool
        Fit and rank every candidate also when there is no gap to explain (the localisation flags nothing,
        or the held-out excess is not material). Off by default: the verdict is ``none`` either way, and the
        fits are most of a diagnosis's time (a no-effect log of the rig benchmark: about 30 s of 31 s).
    extension_gate : float
        A candidate whose parameters extend a nested form (friction's pre-sliding beside the rigid stick) is
        fitted in its nested form first; its extension is fitted too when the nested form removes at least this
        share of the base model's training misfit (it is then a plausible explanation, whose form matters), or
        when the extension's starts at the nested optimum lower the cost by more than BIC charges for it.
        0.5: on the independent LuGre logs the rigid stick removes 95 % and the extension takes the closure from
        94.9 % to 99.8 % (seed 8102); a candidate removing less than half is far from any verdict, and fitting
        its extension in every case cost 6-13 % of a case's time.
    noise_model : {"auto", "white"}
        ``auto``: the channels' noise is coloured where the window medians of the base residual say so
        (:func:`smpc.gap.noise.noise_from_residuals`), white of the model-free standard deviation elsewhere; a
        noise log given to :func:`diagnose` overrides both. ``white``: always the model-free white floor (the
        diagnosis before issue 24).
    line_mains_hz : tuple of float or None
        Mains frequencies [Hz] whose harmonics (up to the 10th) and their aliases at the log's sample rate are
        where narrowband pickup is looked for and removed (:func:`smpc.gap.lines.find_lines`); ``None``: at any
        frequency. Pickup from the mains sits there; a self-sustained oscillation of the loop does not, and it is
        just as coherent from window to window: on the extended set's strain-rate feedback log with a 3.5 ms delay
        (``ind:time_delay/m0/200hz-tipfb-multisine/s5``) a 16.3 Hz oscillation was removed as pickup, the delay
        alone then fitted to 2.2 ms (31 % of the gap), and a torsional mode at 16.3 Hz was accepted beside it.
    power : bool
        Compute the power of a ``none`` (:mod:`smpc.gap.power`): the smallest detectable excess per channel and,
        with a library that has ``smallest_effect``, whether the logs could show each effect at its smallest
        physical size (:func:`smpc.gap.answer.power_verdict`).
    complement_share : float
        An effect added beside the current model must lower the held-out gap by at least this share of what it
        lowers the base model's gap by alone; below it, it substitutes for the current model (explains what that
        already explains, in its own way) rather than adding a second cause, and is not named (listed in
        ``remarks``). 0.2: on the blind finite-element arm and the extended set the wrong effects forward selection
        took beside a right one add 0.0005-0.07 of what they close alone, the named pairs 0.49-1.5
        (:func:`smpc.gap.several._complement_share`). 0 switches the test off.
    polish_reach : float
        A nonsmooth single candidate gets its Nelder-Mead polish only where its held-out excess over the noise
        floor (after least squares) is at most this many times the smallest excess of any candidate, plus
        ``margin - 1`` floor units (:func:`smpc.gap.selection.fitted_candidates`): beyond that the polish changes
        no decision. 10: the polish lowered a least-squares excess 1.6-fold (backlash on its own independent log
        7001) and 3.4-fold (friction on a time-delay log), but 6.5-fold on the blind finite-element arm's motor-side
        backlash (146 -> 22.6 floor units, where the torsional mode's 35.5 was the best least-squares excess): with 4
        that backlash kept its least-squares fit and the verdict became ``unexplained``. ``inf``: every candidate
        polished (the rule before).
    power_share : float
        The share of the library's effects (those with a smallest physical size) that the training and the
        held-out logs must each be able to show at that size for a ``none``; below it the logs are too short or
        too weakly excited and the verdict is ``inconclusive``. At or above it the verdict stays ``none`` and
        names the effects the logs could not show as not ruled out (``power["not_ruled_out"]``). 0.75: a ``none``
        is a statement about the library as a whole, and one or two of its twelve effects at the edge of what a
        log shows (a 13 g payload on a steps-only log, a 5 % gauge nonlinearity where deflections stay small) are
        named rather than withholding it; 0.1 s training logs (20 samples at 200 Hz, less than one shooting
        segment) cannot show five of the twelve (58 % shown) and stay ``inconclusive``. 1.0: every effect must
        show (the rule before).
    """

    segment_s: float = 0.5
    alpha: float = 0.01
    correction: str = "holm"
    margin: float = 1.25
    min_closure: float = 0.9
    channel_min_excess: float = 0.1
    add_closure: float = 0.5
    confound_tol: float = 0.1
    improve_fraction: float = 0.3
    max_effects: int = 3
    screen_top: int = 3
    screen_singles: int = 1
    addition_starts: int = 1
    nonlinear_steps: int = 5
    material_excess: float = 0.15
    item_closure: float = 0.8
    partial_closure: float = 0.8
    bound_tol: float = 0.005
    max_nfev: int = 20
    n_starts: int = 1
    noise_std: tuple[float, ...] | None = None
    horizon_halvings: int = 3
    horizon_eps: float = 1e-3
    rank_without_gap: bool = False
    extension_gate: float = 0.5
    noise_model: str = "auto"
    line_mains_hz: tuple[float, ...] | None = (50.0, 60.0)
    power: bool = True
    power_share: float = 0.75
    complement_share: float = 0.2
    polish_reach: float = 10.0

    def __post_init__(self) -> None:
        if self.noise_model not in ("auto", "white"):
            raise ValidationError("noise_model", f"expected 'auto' or 'white', got {self.noise_model!r}")
        if self.line_mains_hz is not None and not all(float(f) > 0 for f in self.line_mains_hz):
            raise ValidationError("line_mains_hz", f"expected positive frequencies [Hz] or None, got {self.line_mains_hz}")
        if not self.segment_s > 0:
            raise ValidationError("segment_s", f"must be > 0, got {self.segment_s}")
        if not self.polish_reach >= 0:
            raise ValidationError("polish_reach", f"must be >= 0 (inf: polish every candidate), got {self.polish_reach}")
        if not 0 <= self.complement_share <= 1:
            raise ValidationError("complement_share", f"must be in [0, 1], got {self.complement_share}")
        if not 0 < self.power_share <= 1:
            raise ValidationError("power_share", f"must be in (0, 1], got {self.power_share}")
        if not 0 < self.alpha < 1:
            raise ValidationError("alpha", f"must be in (0, 1), got {self.alpha}")
        if self.correction not in ("holm", "bh"):
            raise ValidationError("correction", f"expected 'holm' or 'bh', got {self.correction!r}")
        if not 0 <= self.min_closure <= 1:
            raise ValidationError("min_closure", f"must be in [0, 1], got {self.min_closure}")
        if not self.channel_min_excess >= 0:
            raise ValidationError("channel_min_excess", f"must be >= 0, got {self.channel_min_excess}")
        if not 0 <= self.add_closure <= 1:
            raise ValidationError("add_closure", f"must be in [0, 1], got {self.add_closure}")
        if self.screen_singles < 0:
            raise ValidationError("screen_singles", f"must be >= 0, got {self.screen_singles}")
        if self.addition_starts < 1:
            raise ValidationError("addition_starts", f"must be >= 1, got {self.addition_starts}")
        if self.max_effects < 1:
            raise ValidationError("max_effects", f"must be >= 1, got {self.max_effects}")
        if self.horizon_halvings < 0:
            raise ValidationError("horizon_halvings", f"must be >= 0, got {self.horizon_halvings}")
        if not self.horizon_eps > 0:
            raise ValidationError("horizon_eps", f"must be > 0, got {self.horizon_eps}")
        if not 0 <= self.extension_gate <= 1:
            raise ValidationError("extension_gate", f"must be in [0, 1], got {self.extension_gate}")
