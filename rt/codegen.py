"""C code generation for the offline-tightened SMPC (:class:`smpc.tightened.TightenedSMPC`).

The bundle written by :func:`generate_bundle` is self-contained C11::

    problem_data.h / .c   dimensions, tolerances and every offline array as static const
    smpc_qp.h / .c        dense Goldfarb-Idnani dual active-set QP solver (static work arrays)
    smpc_ctrl.h / .c      Kalman filter, QP ladder, saturated LQR fallback, clamp, safety
    smpc_batch.h / .c     the ladder over many states per call (Monte Carlo studies)
    rig_udp.h / .c        the UDP rig protocol of :mod:`rt.protocol` (client side)
    main.c                the real-time loop (clock_nanosleep on absolute deadlines)
    Makefile              ``make`` -> ``smpc_rt`` and ``libsmpc_ctrl.so`` with -O2 -Wall -Wextra -Werror
    bundle.json           what was exported (dimensions, configuration, checksums)

Exported data (row order and meaning as in :class:`smpc.tightened.TightenedQP`)::

    SMPC_J0[nv][nv]    L^-T with H = L L' (the solver's initial J); SMPC_JT0 its transpose (the
                       solver keeps J transposed)
    SMPC_ZUNC[nv][nx]  -H^-1 F_x: unconstrained minimiser z_unc = ZUNC x (f = F_x x)
    SMPC_H, SMPC_F     H and F_x themselves (documentation, tests)
    SMPC_A[nc][nv]     rows, unit norm; b(x) = B0 + E x (B0_MEAN for mean-only levels)
    SMPC_ROW_LO/HI     the nonzero span [lo, hi) of each row (condensed rows are prefixes)
    slack-scan layout  rows with one nonzero (input boxes) as SMPC_SING_ROW/COL/VAL; the others
                       ("dense") in blocks of 8 scan vectors, zero-padded to SMPC_NDP:
                       a scan vector is a row (SMPC_DENSE_ROW) and, when the QP has it, the row's
                       exact negative (SMPC_DENSE_ROWB, -1: none; the other side of a two-sided
                       bound), so one product gives both slacks; SMPC_NDENSE vectors in all (the
                       singletons are paired the same way, SMPC_SING_ROWB).
                       SMPC_DB[block][8 k + r] is vector r of
                       the block at column k, and the block's columns [SMPC_BLK_LO, SMPC_BLK_HI)
                       hold all its nonzeros. The scan accumulates the 8 rows of a block in
                       registers (independent chains, vectorisable at -O2, no floating-point
                       reassociation) and skips the zero columns of the condensed prediction
                       matrices. SMPC_ROW_POS[i]: row i's dense vector j (j, or SMPC_NDP + j
                       for the negated row), or its singleton vector j (-1 - j, or
                       -1 - (SMPC_NSING + j) for the negated row).
    SMPC_LEVEL_*       the relaxation ladder (mask, exit code, mean-only, never-feasible skip)
    SMPC_CERT0_*       offline Farkas certificates per level (rt.certificates; certificate_arrays)
    SMPC_SHIFT[nc]     row -> the same constraint one prediction step earlier (-1: none): the
                       warm start of the next sample (smpc_warm_shift)
    SMPC_KLQ, ULO/UHI  saturated LQR fallback on the untightened input box
    SMPC_AD, BD, CD    estimator model; SMPC_LK steady-state Kalman gain (current-estimate
                       form (5.13)); SMPC_CPINV initial estimate pinv(C) y

So the step only computes ``z_unc = ZUNC x`` and ``b = b0 + E x`` and runs the solver.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rt.certificates import LevelCertificates, learn_certificates
from smpc.errors import ValidationError
from smpc.kalman import KalmanGains
from smpc.tightened import ROW_TERMINAL, TightenedSMPC

__all__ = ["CodegenOptions", "certificate_arrays", "generate_bundle", "shift_map", "TEMPLATE_DIR", "TEMPLATE_FILES"]

TEMPLATE_DIR = Path(__file__).with_name("templates")
TEMPLATE_FILES = ("smpc_qp.h", "smpc_qp.c", "smpc_ctrl.h", "smpc_ctrl.c", "smpc_batch.h", "smpc_batch.c", "rig_udp.h", "rig_udp.c", "main.c", "Makefile")


@dataclass(frozen=True)
class CodegenOptions:
    """Constants compiled into the bundle.

    Parameters
    ----------
    tau_max : float
        Output clamp [N m] (the drive's limit or tighter).
    max_iter : int
        QP iteration cap (adds + drops) per level.
    tol_feas : float
        Primal feasibility tolerance on unit-norm rows [N m].
    tol_dep : float
        Linear-dependence threshold of the solver.
    max_bad : int
        Consecutive non-finite / stale measurements before the safe state latches.
    max_fail : int
        Consecutive fallbacks (exit code 7) before the safe state latches.
    certificates : int
        Farkas certificates kept per ladder level (0: none). A level found infeasible leaves its
        certificate ``y >= 0, A'y = 0, b(x)'y < 0``; since ``b(x) = b0 + E x`` is affine in the
        state, ``c0 + g'x < 0`` (``c0 = y'b0``, ``g = E'y``) proves the level infeasible at a
        later state at the cost of ``SMPC_NX`` products, and the ladder skips its solve.
    offline_certificates : int
        Certificates per level computed at build time (:mod:`rt.certificates`: the facets of
        the level's feasible-state set seen from an interior point) and compiled in as
        ``SMPC_CERT0_*``; tested before the runtime ones, never overwritten (0: none).
    certificate_rays : int
        Random directions :func:`rt.certificates.learn_certificates` tries per level.
    certificate_seed : int
        Seed of those directions.
    """

    tau_max: float = 0.124
    max_iter: int = 400
    tol_feas: float = 1e-10
    tol_dep: float = 1e-13
    max_bad: int = 3
    max_fail: int = 25
    certificates: int = 8
    offline_certificates: int = 32
    certificate_rays: int = 128
    certificate_seed: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.certificates, bool) or not isinstance(self.certificates, int) or not 0 <= self.certificates <= 1024:
            raise ValidationError("certificates", f"expected an integer in [0, 1024], got {self.certificates!r}")
        for name, cap in (("offline_certificates", 256), ("certificate_rays", 100000)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= cap:
                raise ValidationError(name, f"expected an integer in [0, {cap}], got {v!r}")
        if isinstance(self.certificate_seed, bool) or not isinstance(self.certificate_seed, int):
            raise ValidationError("certificate_seed", f"expected an integer, got {self.certificate_seed!r}")
        if not (isinstance(self.tau_max, (int, float)) and np.isfinite(self.tau_max) and self.tau_max > 0):
            raise ValidationError("tau_max", f"expected a positive finite torque [N m], got {self.tau_max!r}")
        for name in ("max_iter", "max_bad", "max_fail"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValidationError(name, f"expected a positive integer, got {v!r}")
        for name in ("tol_feas", "tol_dep"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v < 1e-3):
                raise ValidationError(name, f"expected a small positive tolerance, got {v!r}")


def _fmt(v: float) -> str:
    r = repr(float(v))
    if r in ("inf", "-inf", "nan"):
        raise ValidationError("data", f"non-finite value {r} cannot be exported")
    return r


def _array(name: str, a: NDArray, ctype: str = "double") -> tuple[str, str]:
    """(declaration, definition) of a static const array (1-D or 2-D)."""
    a = np.asarray(a)
    if ctype == "double":
        conv = _fmt
    else:
        conv = lambda v: str(int(v))  # noqa: E731
    if a.ndim == 1:
        n = max(a.shape[0], 1)
        body = ", ".join(conv(v) for v in a) if a.size else "0"
        return f"extern const {ctype} {name}[{n}];", f"const {ctype} {name}[{n}] = {{{body}}};"
    r, c = a.shape
    rr, cc = max(r, 1), max(c, 1)
    if a.size:
        rows = ",\n    ".join("{" + ", ".join(conv(v) for v in row) + "}" for row in a)
    else:
        rows = "{0}"
    return f"extern const {ctype} {name}[{rr}][{cc}];", f"const {ctype} {name}[{rr}][{cc}] = {{\n    {rows}\n}};"


_BLOCK = 8


def _padded_rows(nc: int, block: int = 4) -> int:
    """``nc`` rounded up to a multiple of ``block`` (>= ``block``)."""
    return max(block, -(-nc // block) * block)


def _pair_rows(A: NDArray[np.float64], rows: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Rows ``rows`` as scan vectors: (first row, its exact negative or -1) in the order of the
    first rows. Two-sided bounds (``c'z <= u``, ``-c'z <= -l``) give the pairs: one product with
    ``z`` serves both slacks (``b_a - a'z`` and ``b_b + a'z``)."""
    first: list[int] = []
    second: list[int] = []
    used: set[int] = set()
    index: dict[bytes, list[int]] = {}  # the exact values (+ 0.0: -0.0 and 0.0 alike) -> rows
    for r in rows.tolist():
        index.setdefault((A[r] + 0.0).tobytes(), []).append(r)
    for r in rows.tolist():
        if r in used:
            continue
        used.add(r)
        partner = next((r2 for r2 in index.get((-A[r] + 0.0).tobytes(), []) if r2 not in used), -1)
        if partner >= 0:
            used.add(partner)
        first.append(r)
        second.append(partner)
    return np.array(first, dtype=np.int64), np.array(second, dtype=np.int64)


def _scan_layout(A: NDArray[np.float64]) -> dict[str, tuple[NDArray, str]]:
    """The slack-scan layout of the rows ``A`` (module docstring): singleton rows apart, the
    others in blocks of ``_BLOCK`` scan vectors with their column ranges; a row and its exact
    negative share a vector (:func:`_pair_rows`)."""
    nc, nv = A.shape
    nz = A != 0.0
    sing_rows = np.flatnonzero(nz.sum(axis=1) == 1)
    dense_rows = np.flatnonzero(nz.sum(axis=1) != 1)
    dense, dense_b = _pair_rows(A, dense_rows)
    sing, sing_b = _pair_rows(A, sing_rows)
    ndp = _padded_rows(dense.size, _BLOCK)
    D = np.zeros((ndp, nv))
    D[:dense.size] = A[dense]
    nb = ndp // _BLOCK
    DB = D.reshape(nb, _BLOCK, nv).transpose(0, 2, 1).reshape(nb, nv * _BLOCK)
    lo = np.zeros(nb, dtype=int)
    hi = np.zeros(nb, dtype=int)
    for bk in range(nb):
        cols = np.flatnonzero(D[bk * _BLOCK:(bk + 1) * _BLOCK].any(axis=0))
        if cols.size:
            lo[bk], hi[bk] = int(cols[0]), int(cols[-1]) + 1
    scol = np.array([int(np.flatnonzero(nz[r])[0]) for r in sing], dtype=int)
    # row -> scan position: dense vector j (first row) j, (second row) ndp + j; singleton vector j:
    # (first row) -1 - j, (second row) -1 - (nsv + j)
    nsv = sing.size
    pos = np.zeros(nc, dtype=int)
    pos[dense] = np.arange(dense.size)
    pb = np.flatnonzero(dense_b >= 0)
    pos[dense_b[pb]] = ndp + pb
    pos[sing] = -1 - np.arange(nsv)
    sb = np.flatnonzero(sing_b >= 0)
    pos[sing_b[sb]] = -1 - (nsv + sb)
    db = np.full(ndp, -1, dtype=int)
    db[:dense.size] = dense_b
    return {
        "SMPC_ROW_POS": (pos, "int"),
        "SMPC_DENSE_ROW": (dense.astype(int), "int"),
        "SMPC_DENSE_ROWB": (db, "int"),
        "SMPC_DB": (DB, "double"),
        "SMPC_BLK_LO": (lo, "int"),
        "SMPC_BLK_HI": (hi, "int"),
        "SMPC_SING_ROW": (sing.astype(int), "int"),
        "SMPC_SING_ROWB": (sing_b.astype(int), "int"),
        "SMPC_SING_COL": (scol, "int"),
        "SMPC_SING_VAL": (A[sing, scol] if sing.size else np.zeros(0), "double"),
    }


def _scan_sizes(arrays: dict[str, tuple[NDArray, str]]) -> dict[str, int]:
    """SMPC_NDENSE / SMPC_NDP / SMPC_NSING of the layout in ``arrays`` (:func:`_scan_layout`)."""
    return {"SMPC_NDENSE": int(arrays["SMPC_DENSE_ROW"][0].size), "SMPC_NDP": int(arrays["SMPC_DENSE_ROWB"][0].size),
            "SMPC_NSING": int(arrays["SMPC_SING_ROW"][0].size)}


def shift_map(base: TightenedSMPC) -> NDArray[np.int32]:
    """Row ``r`` of the QP -> the row of the same constraint one prediction step earlier (-1: none).

    Between two samples the horizon moves by one step, so the constraint active at predicted
    step ``i`` is, at the next sample, the same constraint at step ``i - 1``; terminal rows stay.
    Rows are identified by (kind, step, position within the step's block) of
    :class:`smpc.tightened.TightenedQP`. Exported as ``SMPC_SHIFT`` (``smpc_warm_shift``).
    """
    kind, step = np.asarray(base.qp.kind), np.asarray(base.qp.step)
    pos: dict[tuple[int, int, int], int] = {}
    where = np.zeros(kind.size, dtype=np.int64)
    count: dict[tuple[int, int], int] = {}
    for r, (k, st) in enumerate(zip(kind.tolist(), step.tolist())):
        j = count.get((k, st), 0)
        count[(k, st)] = j + 1
        pos[(k, st, j)] = r
        where[r] = j
    out = np.full(kind.size, -1, dtype=np.int32)
    for r, (k, st) in enumerate(zip(kind.tolist(), step.tolist())):
        if k == ROW_TERMINAL:
            out[r] = r
        else:
            out[r] = pos.get((k, st - 1, int(where[r])), -1)
    return out


def certificate_arrays(certs: list[LevelCertificates] | None, nlevels: int, nx: int) -> dict[str, tuple[NDArray, str]]:
    """The offline certificates as ``SMPC_CERT0_*`` arrays (``certs`` None: none).

    ``SMPC_CERT0_N[level]`` certificates per level; level ``lv``'s ``k``-th is entry ``[lv][k]``
    of ``C0``, ``SUM``, ``MAG0`` and row ``lv * SMPC_NCERT0 + k`` of ``G``, ``MAGG``."""
    counts = [c.count for c in certs] if certs is not None else [0] * nlevels
    if len(counts) != nlevels:
        raise ValidationError("offline_certificates", f"expected one entry per level ({nlevels}), got {len(counts)}")
    k = max([1, *counts])
    c0, sm, m0 = np.zeros((nlevels, k)), np.zeros((nlevels, k)), np.zeros((nlevels, k))
    g, mg = np.zeros((nlevels * k, nx)), np.zeros((nlevels * k, nx))
    for lv, c in enumerate(certs or []):
        n = c.count
        c0[lv, :n], sm[lv, :n], m0[lv, :n] = c.c0, c.sum, c.mag0
        g[lv * k:lv * k + n], mg[lv * k:lv * k + n] = c.g, c.magg
    return {"SMPC_CERT0_N": (np.array(counts, dtype=int), "int"), "SMPC_CERT0_C0": (c0, "double"),
            "SMPC_CERT0_SUM": (sm, "double"), "SMPC_CERT0_MAG0": (m0, "double"), "SMPC_CERT0_G": (g, "double"),
            "SMPC_CERT0_MAGG": (mg, "double")}


def problem_arrays(ctrl: TightenedSMPC, kalman: KalmanGains, certs: list[LevelCertificates] | None = None
                   ) -> dict[str, tuple[NDArray, str]]:
    """The exported arrays by C name: ``{name: (array, ctype)}`` (``certs``: the offline
    certificates, :func:`rt.certificates.learn_certificates`; None: none)."""
    qp = ctrl.qp
    H = np.asarray(qp.H)
    L = np.linalg.cholesky(H)
    J0 = np.linalg.inv(L).T  # L^-T, upper triangular
    Zunc = -np.linalg.solve(H, np.asarray(qp.F_x))
    sysd = ctrl.system
    C = np.asarray(sysd.C)
    A = np.asarray(qp.A, dtype=float).reshape(qp.n_constraints, qp.n_variables)
    nzr = [np.flatnonzero(row) for row in A]
    lo = np.array([int(nz[0]) if nz.size else 0 for nz in nzr], dtype=int)
    hi = np.array([int(nz[-1]) + 1 if nz.size else 0 for nz in nzr], dtype=int)
    masks = np.array([m.astype(np.uint8) for _, m, _ in qp.levels]) if qp.n_constraints else np.zeros((len(qp.levels), 0))
    return {
        "SMPC_J0": (J0, "double"),
        "SMPC_JT0": (J0.T.copy(), "double"),
        "SMPC_ZUNC": (Zunc, "double"),
        "SMPC_H": (H, "double"),
        "SMPC_F": (np.asarray(qp.F_x), "double"),
        "SMPC_A": (A, "double"),
        **_scan_layout(A),
        "SMPC_ROW_LO": (lo, "int"),
        "SMPC_ROW_HI": (hi, "int"),
        "SMPC_B0": (np.asarray(qp.b0), "double"),
        "SMPC_B0_MEAN": (np.asarray(qp.b0_mean), "double"),
        "SMPC_E": (np.asarray(qp.E), "double"),
        "SMPC_LEVEL_MASK": (masks, "unsigned char"),
        "SMPC_LEVEL_CODE": (np.array([c for c, _, _ in qp.levels]), "int"),
        "SMPC_LEVEL_MEAN": (np.array([int(mo) for _, _, mo in qp.levels]), "int"),
        "SMPC_LEVEL_SKIP": (np.array([int(nf) for nf in qp.never_feasible]), "int"),
        "SMPC_SHIFT": (shift_map(ctrl), "int"),
        "SMPC_KLQ": (np.asarray(ctrl.K_lq), "double"),
        "SMPC_ULO": (np.where(np.isfinite(ctrl.u_lo), ctrl.u_lo, -1e300), "double"),
        "SMPC_UHI": (np.where(np.isfinite(ctrl.u_hi), ctrl.u_hi, 1e300), "double"),
        "SMPC_AD": (np.asarray(sysd.A), "double"),
        "SMPC_BD": (np.asarray(sysd.B), "double"),
        "SMPC_CD": (C, "double"),
        "SMPC_LK": (np.asarray(kalman.L), "double"),
        "SMPC_CPINV": (np.linalg.pinv(C), "double"),
        **certificate_arrays(certs, len(qp.levels), sysd.n_states),
    }


def render_problem_data(ctrl: TightenedSMPC, kalman: KalmanGains, options: CodegenOptions,
                        certs: list[LevelCertificates] | None = None) -> tuple[str, str]:
    """Text of ``problem_data.h`` and ``problem_data.c`` (``certs``: the offline certificates)."""
    qp = ctrl.qp
    sysd = ctrl.system
    arrays = problem_arrays(ctrl, kalman, certs)
    if np.asarray(kalman.L).shape != (sysd.n_states, sysd.n_outputs):
        raise ValidationError("kalman", f"expected a gain of shape {(sysd.n_states, sysd.n_outputs)}, got {np.shape(kalman.L)}")
    defs = {
        "SMPC_NX": sysd.n_states, "SMPC_NU": sysd.n_inputs, "SMPC_NY": sysd.n_outputs, "SMPC_N": qp.N,
        "SMPC_NV": qp.n_variables, "SMPC_NC": qp.n_constraints,
        **_scan_sizes(arrays), "SMPC_NLEVELS": len(qp.levels),
        "SMPC_QP_ITER_CAP": options.max_iter, "SMPC_MAX_BAD": options.max_bad, "SMPC_MAX_FAIL": options.max_fail,
        "SMPC_NCERT": options.certificates,
        "SMPC_NCERT0": max([1, *[c.count for c in certs]]) if certs is not None else 1,
    }
    fdefs = {"SMPC_TS": ctrl.Ts, "SMPC_TAU_MAX": options.tau_max, "SMPC_QP_TOL_FEAS": options.tol_feas,
             "SMPC_QP_TOL_DEP": options.tol_dep}
    return render_data("rt/codegen.py: the offline data of the tightened SMPC", "problem_data", defs, fdefs, arrays)


def render_data(origin: str, stem: str, defs: dict[str, int], fdefs: dict[str, float],
                arrays: dict[str, tuple[NDArray, str]]) -> tuple[str, str]:
    """Text of ``stem.h`` (integer and double macros, array declarations) and ``stem.c`` (the arrays)."""
    guard = f"SMPC_{stem.upper()}_H"
    h = [f"/* Generated by {origin}. Do not edit. */", f"#ifndef {guard}", f"#define {guard}", ""]
    h += [f"#define {k} {v}" for k, v in defs.items()]
    h += [f"#define {k} ({_fmt(v)})" for k, v in fdefs.items()]
    h.append("")
    c = [f"/* Generated by {origin.split(':')[0]}. Do not edit. */", f'#include "{stem}.h"', ""]
    for name, (a, ctype) in arrays.items():
        dec, df = _array(name, a, ctype)
        h.append(dec)
        c.append(df)
    h += ["", "#endif", ""]
    c.append("")
    return "\n".join(h), "\n".join(c)


def generate_bundle(ctrl: TightenedSMPC, kalman: KalmanGains, out: str | Path, options: CodegenOptions = CodegenOptions(),
                    metadata: dict[str, Any] | None = None) -> Path:
    """Write the C bundle into ``out`` (created; existing bundle files are overwritten).

    Parameters
    ----------
    ctrl : TightenedSMPC
        The controller whose QP is exported.
    kalman : KalmanGains
        Steady-state filter (:func:`smpc.kalman.steady_state_kalman`) for ``ctrl.system``.
    out : path
        Output directory.
    options : CodegenOptions
    metadata : dict, optional
        Recorded in ``bundle.json``.

    Returns
    -------
    Path
        ``out``.
    """
    if not isinstance(ctrl, TightenedSMPC):
        raise ValidationError("ctrl", f"expected a TightenedSMPC, got {type(ctrl).__name__}")
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    certs = learn_certificates(ctrl.qp, max_per_level=options.offline_certificates, rays=options.certificate_rays,
                               seed=options.certificate_seed)
    hdr, src = render_problem_data(ctrl, kalman, options, certs)
    (outp / "problem_data.h").write_text(hdr)
    (outp / "problem_data.c").write_text(src)
    for name in TEMPLATE_FILES:
        shutil.copyfile(TEMPLATE_DIR / name, outp / name)
    digest = hashlib.sha256((hdr + src).encode()).hexdigest()
    info = {"nx": ctrl.system.n_states, "nu": ctrl.n_inputs, "ny": ctrl.system.n_outputs, "N": ctrl.qp.N,
            "nv": ctrl.qp.n_variables, "nc": ctrl.qp.n_constraints, "Ts": ctrl.Ts,
            "levels": [{"exit_code": int(cd), "rows": int(m.sum()), "mean_only": bool(mo), "skip": bool(nf)}
                       for (cd, m, mo), nf in zip(ctrl.qp.levels, ctrl.qp.never_feasible)],
            "terminal_mean_only": ctrl.terminal_mean_only, "options": options.__dict__,
            "offline_certificates": [{"count": c.count, "rays_found": c.rays_found,
                                      "probes_proved": None if np.isnan(c.probes_proved) else c.probes_proved}
                                     for c in certs],
            "problem_data_sha256": digest, "metadata": metadata or {}}
    (outp / "bundle.json").write_text(json.dumps(info, indent=2, default=str))
    return outp
