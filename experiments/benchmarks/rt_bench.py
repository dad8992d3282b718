"""Benchmark of the compiled QP ladder (ours, C) against DAQP, PIQP and OSQP on the same QPs.

Used by ``smpc rt bench`` (:mod:`smpc_cli.rt`) and ``experiments/benchmarks/bench_rt.py``.

What is timed
-------------
The problem is the offline-tightened SMPC of the chapter 6 arm (``smpc rt build`` defaults, or a
given :class:`rt.build.BuildConfig`): one parametric QP ``min 0.5 z'Hz + (F_x x)'z s.t.
A z <= b0 + E x`` with its relaxation ladder (:class:`smpc.tightened.TightenedQP`). Every solver
gets the same ``H``, ``A`` and the same random states ``x`` (``N(0, diag(scale)^2)``, seeded)
and runs the same ladder: the levels in order (those infeasible for every ``x`` skipped), the
first one solved wins, the saturated LQR law when none is (exit code 7).

- ``ours``: the C library of the bundle through ctypes; the clock brackets only the call of
  ``smpc_solve_state`` (:meth:`rt.binding.CController.solve_state_timed`), i.e. the C ladder
  (``z_unc = ZUNC x``, ``b = b0 + E x``, the dual active-set solves) plus about 0.5 us of ctypes
  overhead. ``ours["native"]`` is the same code timed inside C by ``smpc_rt --bench N
  --bench-states FILE`` on the same states (cycled to ``native_solves`` solves), without Python:
  ``median_us``/``p99_us`` over all solves, ``state_median_us``/``state_p99_us`` over the states
  of each state's fastest solve (the measure of the ctypes figures, without the ctypes call).
- ``daqp``, ``piqp``, ``osqp``: each solver's own Python interface, set up once per ladder level
  (not timed) and then, per state and level, the vector update (``f``, ``b``) and the solve;
  settings are the project's (:mod:`smpc.qp.backends`: tight tolerances). The clock brackets
  the updates and solves of the levels tried (the Python-side ``f``, ``b`` products are outside).

Every state is solved ``repeats`` times by every solver; a state's time is the fastest of its
repeats. Two orders are timed:

- the headline figures (``median_us``, ``p99_us``, ``max_us``): each repeat runs every solver
  over all the states in turn, one solver at a time (as a controller loop that runs one solver:
  its data stays in cache between solves). The repeats alternate the solvers, so a slow patch of
  the shared machine is spread over all of them;
- ``interleaved``: the solvers take turns state by state, so that each solve starts with caches
  the other solvers' runs have just filled with their own data (a cold-cache figure).

Reported per solver: ``median_us``, ``p99_us`` and ``max_us`` over the states, ``max_abs_err``,
``exit_code_mismatches``, and ``interleaved`` (``median_us``, ``p99_us``, ``max_us``).

The closed-loop problem set (``closed_loop``)
--------------------------------------------
Random states are the stress test (most are far outside the region the loop visits, with many
active rows). The rig solves something else: consecutive samples of a trajectory. ``closed_loop``
takes the states of ``closed_loop_runs`` runs of the chapter 6 manoeuvre (-90 deg to rest, torque
noise W, :func:`closed_loop_states`) and times every solver over them in trajectory order, one
solver at a time over all runs per repeat (as in a loop that runs one solver: its data stays in
cache, warm starts carry over). ``ours`` is warm-started the loop's way (``smpc_solve_state_next``:
the previous sample's active set shifted by one prediction step), ``ours_cold`` starts from
scratch at every sample; ``ours["native"]`` is ``smpc_rt --bench-warm STEPS`` on the same
sequences. OSQP keeps its previous iterate (its own warm start); the DAQP and PIQP Python
interfaces start cold.

Reference of ``max_abs_err``
----------------------------
``max_abs_err = max over states |u - u_ref|`` for the applied command ``u`` (the first move).
``u_ref`` is an *exact* reference solve: on the level where PIQP's ladder succeeds, the
equality-constrained QP on the rows PIQP's answer shows active (slack < 1e-7, see
:func:`experiments.benchmarks.qp_ladder.reference_ladder`) is solved from its KKT system and accepted when it is primal feasible
(1e-9), stationary and its multipliers are >= -1e-9 (an optimality certificate); otherwise
PIQP's own solution is the reference (counted in ``reference["piqp_fallbacks"]``). Where no level is feasible, ``u_ref`` is the saturated LQR law.
``max_abs_err_z`` is the same over the whole plan ``z`` (states where both solved a level).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import subprocess
import tempfile
from collections import Counter
from pathlib import Path
from typing import Any, Callable

import numpy as np
from numpy.typing import NDArray

from experiments.benchmarks.qp_ladder import (
    COMPETITORS, Ladder, LadderAnswer, LadderSolver, reference_ladder, start_solvers,
)
from smpc.errors import ValidationError

__all__ = ["COMPETITORS", "DEFAULT_SCALE", "LadderAnswer", "sample_states", "reference_ladder", "run_bench",
           "format_table"]

#: standard deviations of the random arm states: alpha [rad], delta [-], alpha' [rad/s], delta' [1/s]
DEFAULT_SCALE = (0.8, 1e-3, 0.5, 0.03)


def sample_states(n: int, seed: int = 0, scale: tuple[float, ...] = DEFAULT_SCALE) -> NDArray[np.float64]:
    """``n`` random states ``x ~ N(0, diag(scale)^2)`` from ``numpy.random.default_rng(seed)``.

    Parameters
    ----------
    n : int
        Number of states (>= 1).
    seed : int
        Generator seed.
    scale : tuple of float
        Standard deviation per state component.

    Returns
    -------
    (n, len(scale)) array
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValidationError("states", f"expected a positive integer, got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValidationError("seed", f"expected an integer, got {seed!r}")
    s = np.asarray(scale, dtype=float)
    if s.ndim != 1 or not np.all(np.isfinite(s)) or np.any(s < 0):
        raise ValidationError("scale", f"expected nonnegative finite standard deviations, got {scale!r}")
    return np.random.default_rng(seed).normal(size=(n, s.size)) * s


# ------------------------------------------------------------------------------------ the benchmark
def _stats(seconds: list[float]) -> dict[str, float]:
    us = 1e6 * np.asarray(seconds, dtype=float)
    return {"median_us": round(float(np.median(us)), 3), "p99_us": round(float(np.percentile(us, 99)), 3),
            "max_us": round(float(np.max(us)), 3)}


def _errors(answers: list[LadderAnswer], refs: list[LadderAnswer]) -> dict[str, Any]:
    eu, ez, mism = 0.0, 0.0, 0
    for a, r in zip(answers, refs):
        eu = max(eu, float(np.max(np.abs(a.u - r.u))))
        if a.z is not None and r.z is not None:
            ez = max(ez, float(np.max(np.abs(a.z - r.z))))
        mism += a.exit_code != r.exit_code
    return {"max_abs_err": eu, "max_abs_err_z": ez, "exit_code_mismatches": int(mism)}


def _native(executable: Path | None, X: NDArray[np.float64], solves: int, seq: int = 0) -> dict[str, Any]:
    if executable is None or not Path(executable).is_file():
        return {"skipped": "the smpc_rt executable was not built"}
    with tempfile.TemporaryDirectory(prefix="smpc_bench_") as d:
        f = Path(d) / "states.txt"
        np.savetxt(f, X, fmt="%.17g")
        cmd = [str(executable), "--bench", str(solves), "--bench-states", str(f)]
        if seq:
            cmd += ["--bench-warm", str(seq)]
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if proc.returncode != 0:
        return {"skipped": f"smpc_rt --bench failed ({proc.returncode}): {proc.stderr.strip()}"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def closed_loop_states(cc: Any, ctrl: Any, runs: int, steps: int, seed: int, W: float,
                       theta0_deg: float = -90.0) -> NDArray[np.float64]:
    """The states the QP sees along ``runs`` closed-loop runs of the chapter 6 manoeuvre.

    Each run starts at ``theta = theta0_deg`` at rest and applies the compiled ladder at the true
    state (state feedback, as the thesis's 6.6 study), warm-started from the previous sample;
    the plant is the controller's model ``x+ = A x + B u + F w`` with ``w ~ N(0, W)`` held over
    each sample (``numpy.random.default_rng(seed)``, runs consecutive).

    Returns
    -------
    (runs, steps, nx) array
    """
    for name, v in (("runs", runs), ("steps", steps)):
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise ValidationError(name, f"expected a positive integer, got {v!r}")
    sysd = ctrl.system
    A, B, F = np.asarray(sysd.A), np.asarray(sysd.B), np.asarray(sysd.F)
    if F.shape[1] == 0:
        F = B
    rng = np.random.default_rng(seed)
    out = np.empty((runs, steps, A.shape[0]))
    for r in range(runs):
        x = np.zeros(A.shape[0])
        x[0] = math.radians(theta0_deg)
        warm = cc.new_warm(1)[0]
        for k in range(steps):
            out[r, k] = x
            st, _ = cc.solve_state_warm_timed(x, warm)
            x = A @ x + B @ st.u + F @ rng.normal(0.0, math.sqrt(W), F.shape[1])
    return out


def _time_closed_loop(cc: Any, active: dict[str, LadderSolver], names: list[str], S: NDArray[np.float64], repeats: int,
                      refs: list[LadderAnswer]) -> dict[str, Any]:
    """Every solver along the runs ``S`` (runs, steps, nx) in order, one solver at a time over all
    runs per repeat; ours warm-started (``ours``) and cold (``ours_cold``)."""
    runs, steps, _ = S.shape
    n = runs * steps
    keys = ["ours", "ours_cold", *names]
    best = {k: [math.inf] * n for k in keys}
    answers: dict[str, list[LadderAnswer | None]] = {k: [None] * n for k in keys}
    its = {"ours": [0] * n, "ours_cold": [0] * n}
    certified = 0  # levels skipped by a certificate in the last pass of "ours"

    def run_ours(key: str, warm_start: bool) -> None:
        nonlocal certified
        cc.certificates(True, reset=True)  # learnt along the trajectories of this pass only, as on the rig
        if key == "ours":
            certified = 0
        for r in range(runs):
            warm = cc.new_warm(1)[0]
            for k in range(steps):
                i, x = r * steps + k, S[r, k]
                c, dt = cc.solve_state_warm_timed(x, warm) if warm_start else cc.solve_state_timed(x)
                best[key][i] = min(best[key][i], dt)
                answers[key][i] = LadderAnswer(c.u, c.z if c.level >= 0 else None, int(c.exit_code), dt)
                its[key][i] = int(c.iterations)
                if key == "ours":
                    certified += int(c.certified)

    sink = io.StringIO()
    with contextlib.redirect_stdout(sink):
        for _ in range(repeats):
            # solver by solver, each over the whole trajectory set: as in a loop that runs one solver
            # (its data stays in cache between samples, warm starts carry over)
            run_ours("ours", True)
            run_ours("ours_cold", False)
            for nm in names:
                for i, x in enumerate(S.reshape(n, -1)):
                    a = active[nm].solve(x)
                    best[nm][i] = min(best[nm][i], a.seconds)
                    answers[nm][i] = a
    out: dict[str, Any] = {}
    for k in keys:
        ans = [a for a in answers[k] if a is not None]
        out[k] = {**_stats(best[k]), **_errors(ans, refs)}
        if k in its:
            out[k].update(median_iterations=float(np.median(its[k])), max_iterations=int(max(its[k])),
                          mean_iterations=float(np.mean(its[k])))
    out["ours"]["timing"] = ("ctypes call of smpc_solve_state_next (shift + smpc_solve_state_warm from the previous "
                             "sample's active set: the rig loop's way; cold at each run's start; Farkas certificates "
                             "of infeasible levels learnt along this pass)")
    out["ours"]["certified_levels"] = certified
    out["ours_cold"]["timing"] = "ctypes call of smpc_solve_state (cold start at every sample)"
    out["ours"]["exit_codes"] = {str(k): v for k, v in sorted(Counter(a.exit_code for a in answers["ours"]
                                                                       if a is not None).items())}
    for nm in names:
        out[nm]["timing"] = (f"{nm} Python interface: update + solve per level tried, in trajectory order "
                             f"({'warm-started from the previous solution' if nm == 'osqp' else 'no warm start'})")
    return out


def _check_bench_args(repeats: int, closed_loop_runs: int, closed_loop_steps: int, native_solves: int,
                      solvers: tuple[str, ...]) -> None:
    """The settings of :func:`run_bench` (errors name the field)."""
    if isinstance(repeats, bool) or not isinstance(repeats, int) or repeats < 1:
        raise ValidationError("repeats", f"expected a positive integer, got {repeats!r}")
    if isinstance(closed_loop_runs, bool) or not isinstance(closed_loop_runs, int) or closed_loop_runs < 0:
        raise ValidationError("closed_loop_runs", f"expected a nonnegative integer, got {closed_loop_runs!r}")
    if isinstance(closed_loop_steps, bool) or not isinstance(closed_loop_steps, int) or closed_loop_steps < 1:
        raise ValidationError("closed_loop_steps", f"expected a positive integer, got {closed_loop_steps!r}")
    if isinstance(native_solves, bool) or not isinstance(native_solves, int) or not 0 <= native_solves <= 200000:
        raise ValidationError("native_solves", f"expected an integer in 0..200000, got {native_solves!r}")
    unknown = [s for s in solvers if s not in COMPETITORS]
    if unknown:
        raise ValidationError("solvers", f"unknown {unknown}; expected some of {list(COMPETITORS)}")



def _time_random_states(cc: Any, active: dict[str, LadderSolver], names: list[str], X: NDArray[np.float64],
                        repeats: int) -> tuple[dict[str, list[float]], dict[str, list[float]],
                                               dict[str, list[LadderAnswer | None]], list[int], list[int]]:
    """Time ours (``cc``) and the solvers ``names`` on the states ``X``: solver by solver (the headline, in an
    order that alternates between repeats) and interleaved state by state; the fastest of ``repeats``.

    Returns the best times [s] (solver by solver, interleaved), the answers, our iterations and our
    certified levels per state.
    """
    keys = ["ours", *names]
    states = X.shape[0]
    best: dict[str, list[float]] = {n: [math.inf] * states for n in keys}
    best_il: dict[str, list[float]] = {n: [math.inf] * states for n in keys}
    answers: dict[str, list[LadderAnswer | None]] = {n: [None] * states for n in keys}
    its: list[int] = [0] * states
    certs: list[int] = [0] * states
    # the certificate cache off: a repeated state would be proved infeasible by its own certificate;
    # the offline certificates compiled into the bundle (computed from the problem, not from states) on
    cc.certificates(False, reset=True)
    cc.offline_certificates(True)
    # warm-up (caches, lazy imports), not timed
    for x in X[: min(states, 20)]:
        cc.solve_state_timed(x)
        for n in names:
            with contextlib.redirect_stdout(io.StringIO()):  # OSQP 1.x prints a polishing notice
                active[n].solve(x)

    def one(n: str, i: int, x: NDArray[np.float64], into: dict[str, list[float]]) -> None:
        if n == "ours":
            c, dt = cc.solve_state_timed(x)
            answers[n][i] = LadderAnswer(c.u, c.z if c.level >= 0 else None, int(c.exit_code), dt)
            its[i] = int(c.iterations)
            certs[i] = int(c.certified)
        else:
            a = active[n].solve(x)
            dt = a.seconds
            answers[n][i] = a
        into[n][i] = min(into[n][i], dt)

    sink = io.StringIO()
    with contextlib.redirect_stdout(sink):
        for rep in range(repeats):
            # solver by solver (the headline), in an order that alternates between repeats
            for n in (keys if rep % 2 == 0 else keys[::-1]):
                for i, x in enumerate(X):
                    one(n, i, x, best)
            # interleaved state by state
            for i, x in enumerate(X):
                for n in keys:
                    one(n, i, x, best_il)
    return best, best_il, answers, its, certs


def _ours_entry(cc: Any, best: dict[str, list[float]], best_il: dict[str, list[float]],
                answers: dict[str, list[LadderAnswer | None]], its: list[int], certs: list[int],
                refs: list[LadderAnswer]) -> dict[str, Any]:
    """The ``ours`` entry of the random states: times, errors against the reference, iterations, exit codes."""
    certified_random = sum(certs)
    ours_ans = [a for a in answers["ours"] if a is not None]
    return {**_stats(best["ours"]), **_errors(ours_ans, refs), "interleaved": _stats(best_il["ours"]),
            "median_iterations": float(np.median(its)), "max_iterations": int(max(its)),
            "exit_codes": {str(k): v for k, v in sorted(Counter(a.exit_code for a in ours_ans).items())},
            "offline_certificates": [cc.offline_certificate_count(lv) for lv in range(cc.nlevels)],
            "certified_levels": int(certified_random),
            "timing": "ctypes call of smpc_solve_state (C ladder + ~0.5 us ctypes overhead; no certificate "
                      "cache; the bundle's offline certificates on)"}


def _closed_loop_section(cc: Any, res: Any, active: dict[str, LadderSolver], names: list[str], skipped: dict[str, str],
                         solvers: tuple[str, ...], piqp_s: LadderSolver, cfg: Any, seed: int, repeats: int,
                         native_solves: int, closed_loop_runs: int, closed_loop_steps: int) -> dict[str, Any]:
    """The ``closed_loop`` section: the states of closed-loop runs of the chapter 6 manoeuvre, solved in order."""
    S = closed_loop_states(cc, res.controller, closed_loop_runs, closed_loop_steps, seed, cfg.problem.W)
    flat = S.reshape(-1, S.shape[2])
    crefs = []
    for x in flat:
        r, _ = reference_ladder(piqp_s, x)
        crefs.append(r)
    cl = _time_closed_loop(cc, active, names, S, repeats, crefs)
    if native_solves:
        cl["ours"]["native"] = _native(res.executable, flat, max(native_solves, flat.shape[0]),
                                       seq=closed_loop_steps)
    for n in COMPETITORS:
        if n in solvers and n not in names:
            cl[n] = {"median_us": None, "p99_us": None, "max_abs_err": None,
                     "skipped": skipped.get(n, f"{n} was not run")}
    cl["config"] = {"runs": closed_loop_runs, "steps": closed_loop_steps, "seed": seed, "theta0_deg": -90.0,
                    "W": cfg.problem.W, "states": int(flat.shape[0]),
                    "what": "states of closed-loop runs of the chapter 6 manoeuvre (state feedback through "
                            "the compiled ladder, torque noise N(0, W)), solved in trajectory order"}
    return cl


def run_bench(states: int = 500, *, seed: int = 0, repeats: int = 3, scale: tuple[float, ...] = DEFAULT_SCALE,
              build: Any = None, native_solves: int = 20000, solvers: tuple[str, ...] = COMPETITORS,
              progress: Callable[[str], None] | None = None, closed_loop_runs: int = 10,
              closed_loop_steps: int = 250) -> dict[str, Any]:
    """Build the bundle in a temporary directory and time every solver on the same states.

    Parameters
    ----------
    states : int
        Number of random states.
    seed : int
        Seed of :func:`sample_states`.
    repeats : int
        Solves per state and solver; a state's time is the fastest.
    scale : tuple of float
        Standard deviations of the states.
    build : rt.build.BuildConfig, optional
        The problem (default: the chapter 6 arm).
    native_solves : int
        Solves of ``smpc_rt --bench`` (cycling the states; 0: skip the native figure).
    solvers : tuple of str
        Competitors among :data:`COMPETITORS`; one that is not installed is reported as skipped.
    progress : callable, optional
        Called with short status lines.
    closed_loop_runs, closed_loop_steps : int
        The second problem set, ``closed_loop`` (:func:`closed_loop_states`): the states of this
        many runs of the chapter 6 manoeuvre, solved in order (0 runs: skip it).

    Returns
    -------
    dict
        ``{"ours": {...}, "daqp": {...}, "piqp": {...}, "osqp": {...}, "config": {...},
        "reference": {...}}``; each solver entry has ``median_us``, ``p99_us``, ``max_us``,
        ``max_abs_err``, ``max_abs_err_z``, ``exit_code_mismatches`` (a skipped one: ``None``
        values and ``skipped``); ``ours`` also ``median_iterations``, ``max_iterations``,
        ``native`` and ``exit_codes``. ``closed_loop`` holds the same entries for the
        closed-loop states (``ours`` warm-started as the rig's loop, ``ours_cold`` from scratch,
        ``ours["native"]`` from ``smpc_rt --bench-warm``) and its ``config``.

    Raises
    ------
    ValidationError
        A bad setting (named).
    rt.binding.BuildError
        The bundle did not compile.
    """
    from rt.binding import CController
    from rt.build import BuildConfig, build_bundle

    _check_bench_args(repeats, closed_loop_runs, closed_loop_steps, native_solves, solvers)
    say = progress or (lambda s: None)
    X = sample_states(states, seed, scale)
    cfg = build if build is not None else BuildConfig()
    with tempfile.TemporaryDirectory(prefix="smpc_rt_bench_") as d:
        say("building the bundle")
        res = build_bundle(cfg, Path(d))
        cc = CController(res.library)  # loads a private copy: survives the directory
        ladder = Ladder(res.controller)
        if X.shape[1] != cc.nx:
            raise ValidationError("scale", f"expected {cc.nx} standard deviations (one per state), got {X.shape[1]}")
        active, skipped = start_solvers(ladder, solvers)
        piqp_s = active["piqp"]
        say(f"reference solves of {states} states")
        refs, certified = [], 0
        for x in X:
            r, ok = reference_ladder(piqp_s, x)
            refs.append(r)
            certified += ok
        names = [s for s in solvers if s in active]
        say(f"timing {['ours', *names]} x {repeats} repeats, solver by solver and interleaved")
        best, best_il, answers, its, certs = _time_random_states(cc, active, names, X, repeats)
        out: dict[str, Any] = {"ours": _ours_entry(cc, best, best_il, answers, its, certs, refs)}
        if native_solves:
            say(f"native smpc_rt --bench {native_solves}")
            out["ours"]["native"] = _native(res.executable, X, native_solves)
        for n in COMPETITORS:
            if n in active and n in names:
                out[n] = {**_stats(best[n]), **_errors([a for a in answers[n] if a is not None], refs),
                          "interleaved": _stats(best_il[n]),
                          "timing": f"{n} Python interface: update + solve per level tried"}
            elif n in solvers:
                out[n] = {"median_us": None, "p99_us": None, "max_abs_err": None,
                          "skipped": skipped.get(n, f"{n} was not run")}
        if closed_loop_runs:
            say(f"closed loop: {closed_loop_runs} runs x {closed_loop_steps} steps of the chapter 6 manoeuvre")
            out["closed_loop"] = _closed_loop_section(cc, res, active, names, skipped, solvers, piqp_s, cfg, seed,
                                                      repeats, native_solves, closed_loop_runs, closed_loop_steps)
    out["config"] = {"states": states, "seed": seed, "repeats": repeats, "scale": list(map(float, scale)),
                     "native_solves": native_solves, "problem": "chapter6 arm (smpc rt build defaults)"
                     if build is None else "given BuildConfig", "nv": cc.nv, "nc": cc.nc,
                     "levels": [code for code, _, _, _ in ladder.levels], "target": {"median_us": 10.0, "p99_us": 50.0}}
    out["reference"] = {"kind": "KKT solve on PIQP's active set, certified (primal 1e-9, stationarity, multipliers >= -1e-9); "
                                "PIQP's own solution where the certificate fails; saturated LQR where no level "
                                "is feasible", "certified": int(certified), "piqp_fallbacks": int(states - certified),
                        "exit_codes": {str(k): v for k, v in sorted(Counter(r.exit_code for r in refs).items())}}
    return out


def _table_rows(section: dict[str, Any], names: tuple[str, ...], native_label: str) -> list[str]:
    lines = []
    for n in names:
        r = section.get(n)
        if r is None:
            continue
        if r.get("median_us") is None:
            lines.append(f"{n:<9} skipped: {r.get('skipped', '')}")
            continue
        il = r.get("interleaved")
        tail = f" {il['median_us']:>9.2f} / {il['p99_us']:.2f}" if il else ""
        lines.append(f"{n:<9} {r['median_us']:>9.2f} {r['p99_us']:>10.2f} {r['max_abs_err']:>12.3g} "
                     f"{r.get('exit_code_mismatches', 0):>14d}{tail}")
    nat = section.get("ours", {}).get("native", {})
    if "median_us" in nat:
        lines.append(f"{'native':<9} {nat['median_us']:>9.2f} {nat['p99_us']:>10.2f}   ({native_label}, "
                     f"{nat['solves']} solves, over all solves)")
    if "state_median_us" in nat:
        lines.append(f"{'native':<9} {nat['state_median_us']:>9.2f} {nat['state_p99_us']:>10.2f}   (the same, "
                     f"each state's fastest of its {nat['solves'] // max(1, nat['states'])} solves)")
    return lines


def format_table(result: dict[str, Any]) -> str:
    """A short human-readable table of :func:`run_bench`'s result."""
    lines = [f"{'solver':<9} {'median_us':>9} {'p99_us':>10} {'max_abs_err':>12} {'code_mismatch':>14} "
             f"{'interleaved median / p99':>24}"]
    lines += _table_rows(result, ("ours", *COMPETITORS), "smpc_rt --bench")
    cl = result.get("closed_loop")
    if cl:
        c = cl["config"]
        lines.append(f"closed loop ({c['runs']} runs x {c['steps']} steps of the chapter 6 manoeuvre, in order):")
        lines += _table_rows(cl, ("ours", "ours_cold", *COMPETITORS), f"smpc_rt --bench-warm {c['steps']}")
    return "\n".join(lines)
