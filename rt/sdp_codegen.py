"""C code generation for the structured P4 solver and Algorithm 1 (issue 15, the C path).

:func:`generate_sdp_bundle` writes a self-contained C99 bundle of the stochastic MPC of chapter 6
(:class:`smpc.stochastic.StochasticMPC`, or one :class:`smpc.sdp.p4.P4Problem`)::

    sdp_data.h            the sizes (SDP_NX, SDP_NU, SDP_N, SDP_NZ, SDP_P, SDP_NRMAX, SDP_NBX, SDP_NCU,
                          SDP_NLEV): what the solver's work arrays are compiled for
    sdp_data.c            the problem: one ``const smpc_sdp_data_t smpc_sdp_data`` (smpc_sdp.h) pointing
                          at file-static const arrays, with its scalars, caps and flags
    smpc_sdp.h / .c       the structured dual solver of one P4 level (smpc/sdp/structured.py in C),
                          its state in a caller-owned ``smpc_sdp_solver_t``
    smpc_sdp_ctrl.h / .c  Algorithm 1 (smpc/relaxation.py) with the stability memory (6.33), its state in a
                          caller-owned ``smpc_sdp_ctrl_t``

The problem is data, not code: one library runs any number of solver instances, of its own problem
or of others of the same sizes (``sdp_arrays(..., data_name=...)`` writes such a data file with another
symbol, compiled beside the bundle's; :class:`rt.sdp_binding.CStructuredSDP` takes the symbol's name).

Exported data (``smpc_sdp_data_t`` fields; scaled coordinates of :class:`P4Problem`, the objective
divided by its ``cost_scale``; the same matrices :class:`smpc.sdp.structured.StructuredP4` builds)::

    A, B, FWF, X1, Q, R, S                 model and weights (Q, R, S / cost_scale)
    PHI, GAM, H, HL, FX, CX                condensed prediction (5.7), H = L L'
    ROW_*                                  the rows of every level (smpc.sdp.structure), levels P3, P3',
                                           P3'', P3''', P3iv, P3v at LEV_OFF[l] .. LEV_OFF[l + 1]
    ROW_PAR, ROW_PIDX                      how kappa and rhs follow px, pu (below)
    CM, EM, LT                             per row: C (mean inputs), E (state), H^-1 C'
    HCC + HCC_OFF                          per level C H^-1 C' (nr x nr)
    SHIFT                                  per row: the same row one stage later (warm start)

A row's slope and right side (``ROW_PAR``; :meth:`smpc.sdp.scaled.ScaledP4.kappas`): 0 fixed (``ROW_KAP``,
``ROW_RHS``), 1 ``rx1`` of state constraint ``PIDX`` (X(1) is data), 2 ``kx, rx``, 3 ``ru0``
(U(0) = 0), 4 ``ku, ru``. The ladder (:mod:`smpc.relaxation`, :mod:`smpc.stability`) adds the
unscaled model, weights and scales, the ISS constants (6.40), (6.41), the LQ gain and input box of
the fallback law, the probabilities and ``mu`` (``has_ladder`` 0 and NULL pointers without it).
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

from rt.binding import compile_sources
from rt.codegen import TEMPLATE_DIR, render_data
from smpc.errors import ValidationError
from smpc.sdp import structured
from smpc.sdp.p4 import Level, P4Problem
from smpc.sdp.structure import level_rows
from smpc.sdp.structured import StructuredLevel, StructuredP4

__all__ = ["LEVELS", "SDP_DATA_NAME", "SDP_TEMPLATE_FILES", "SDPCodegenOptions", "compile_sdp_shared",
           "generate_sdp_bundle", "sdp_arrays"]

#: the levels in the C order (index = SDP level number)
LEVELS = (Level.P3, Level.P3p, Level.P3pp, Level.P3ppp, Level.P3iv, Level.P3v)
SDP_TEMPLATE_FILES = ("smpc_sdp.h", "smpc_sdp.c", "smpc_sdp_ctrl.h", "smpc_sdp_ctrl.c")
SDP_SOURCES = ("sdp_data.c", "smpc_sdp.c", "smpc_sdp_ctrl.c")
#: the symbol of the bundle's problem (``const smpc_sdp_data_t``) in ``sdp_data.c``
SDP_DATA_NAME = "smpc_sdp_data"
#: the compiled sizes (``sdp_data.h``); the other sizes of ``solver_arrays`` are fields of the data
SDP_SIZE_MACROS = ("SDP_NX", "SDP_NU", "SDP_N", "SDP_NZ", "SDP_P", "SDP_NRMAX", "SDP_NBX", "SDP_NCU", "SDP_NLEV")
#: ``smpc_sdp_data_t``'s integer and double fields: their values' names in ``sdp_arrays``
_INT_FIELDS = {"n": "SDP_NX", "m": "SDP_NU", "N": "SDP_N", "nz": "SDP_NZ", "p": "SDP_P", "nrtot": "SDP_NRTOT",
               "nrmax": "SDP_NRMAX", "nbx": "SDP_NBX", "ncu": "SDP_NCU", "nlev": "SDP_NLEV",
               "stability": "SDP_STABILITY", "first_exact": "SDP_FIRST_EXACT", "max_iter": "SDP_MAX_ITER",
               "ls_iter": "SDP_LS_ITER", "ls_short": "SDP_LS_SHORT", "boxqp_iter": "SDP_BOXQP_ITER",
               "has_ladder": "SDP_HAS_LADDER", "has_terminal": "SDP_HAS_TERMINAL", "p3_skip": "SDP_P3_SKIP",
               "search_bisection": "SDP_SEARCH_BISECTION"}
_FLOAT_FIELDS = {"eps": "SDP_EPS", "cost_scale": "SDP_COST_SCALE", "cand_margin": "SDP_CAND_MARGIN",
                 "cert_start": "SDP_CERT_START", "cert_growth": "SDP_CERT_GROWTH", "stab_margin": "SDP_STAB_MARGIN",
                 "mu": "SDP_MU", "c1p": "SDP_C1P", "c2p": "SDP_C2P", "lmin_q": "SDP_LMIN_Q", "lmax_p": "SDP_LMAX_P"}
#: the pointer fields (``SDP_`` + field: the array of ``solver_arrays`` / ``ladder_arrays``)
_ARRAY_FIELDS = ("A", "B", "FWF", "X1", "Q", "R", "S", "PHI", "GAM", "H", "HL", "FX", "CX", "LEV_OFF", "HCC_OFF",
                 "ROW_KIND", "ROW_STAGE", "ROW_PAR", "ROW_PIDX", "SHIFT", "ROW_COEF", "ROW_KAP", "ROW_RHS", "CM", "EM",
                 "LT", "HCC", "XMAX", "UMAX", "VAR1", "VE", "TX", "TU", "QS", "AU", "BU", "QU", "RU", "SU", "KLQ",
                 "ULO", "UHI", "PX0", "PU0")

PAR_FIXED, PAR_RX1, PAR_RX, PAR_RU0, PAR_RU = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class SDPCodegenOptions:
    """Caps compiled into the solver (the Python solver's defaults: :class:`StructuredP4`).

    Parameters
    ----------
    max_iter : int
        Newton iterations per level solve (``StructuredP4.max_iter``).
    line_search : int
        Armijo halvings per Newton iteration along the full model's step (``structured.LS_ITER``).
    line_search_short : int
        Armijo halvings along the restricted model's step before the full model is formed
        (``structured.LS_SHORT``).
    box_qp_iter : int
        Active-set iterations of the model step's bound-constrained QP.
    """

    max_iter: int = 60
    line_search: int = structured.LS_ITER
    box_qp_iter: int = 400
    line_search_short: int = structured.LS_SHORT

    def __post_init__(self) -> None:
        for name in ("max_iter", "line_search", "box_qp_iter", "line_search_short"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 100000:
                raise ValidationError(name, f"expected an integer in [1, 100000], got {v!r}")


def _row_params(level: Level, family: NDArray[np.int64], stage: NDArray[np.int64],
                block: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """``SDP_ROW_PAR`` and ``SDP_ROW_PIDX`` of a level's rows (module notes)."""
    par = np.zeros(family.size, dtype=np.int64)
    if level in (Level.P3, Level.P3p):
        par[(family == 0) & (stage == 1)] = PAR_RX1
        par[(family == 0) & (stage >= 2)] = PAR_RX
        par[(family == 1) & (stage == 0)] = PAR_RU0
        par[(family == 1) & (stage >= 1)] = PAR_RU
    return par, np.where(par == PAR_FIXED, 0, block)


def _structured(problem: P4Problem) -> StructuredP4:
    if problem.structured is not None:
        return problem.structured
    if problem.data.feedback_horizon is not None:
        raise ValidationError("problem", "the structured solver needs feedback_horizon=None (all gains free)")
    return StructuredP4(problem.scaled)


def solver_arrays(problem: P4Problem, px: NDArray[np.float64], pu: NDArray[np.float64]
                  ) -> tuple[dict[str, tuple[NDArray, str]], dict[str, int]]:
    """The solver's arrays (``{name: (array, ctype)}``) and sizes of ``problem`` (rows' structure from
    the probabilities ``px``, ``pu``; their values are recomputed in C from any probabilities)."""
    s = _structured(problem)
    d = problem.data
    n, m, N = d.n, d.m, d.N
    p = max(n, m)
    cols: dict[str, list[NDArray]] = {k: [] for k in ("kind", "stage", "coef", "kap", "rhs", "par", "pidx", "shift",
                                                        "C", "E", "LT")}
    hcc, off, hoff = [], [0], [0]
    for level in LEVELS:
        rows = level_rows(problem.scaled, level, px, pu)
        lv = StructuredLevel(s, rows)
        par, pidx = _row_params(level, rows.family, rows.stage, rows.block)
        for k, v in (("kind", rows.kind), ("stage", rows.stage), ("coef", rows.coef), ("kap", rows.kappa),
                     ("rhs", rows.rhs), ("par", par), ("pidx", pidx), ("shift", lv.shift), ("C", lv.C), ("E", lv.E),
                     ("LT", lv.L.T)):
            cols[k].append(np.asarray(v))
        hcc.append(lv.Hcc.reshape(-1))
        off.append(off[-1] + rows.size)
        hoff.append(hoff[-1] + rows.size ** 2)
    cat = {k: np.concatenate(v) if sum(a.shape[0] for a in v) else np.zeros((0,) + v[0].shape[1:]) for k, v in cols.items()}
    nrt = off[-1]
    two = lambda a, c: a.reshape(max(nrt, 1), c) if nrt else np.zeros((1, c))  # noqa: E731
    r, sc = problem.scaled.Bxs.shape[0], problem.scaled.Cus.shape[0]
    var1 = np.einsum("ij,jk,ik->i", problem.scaled.Bxs, problem.scaled.X1s, problem.scaled.Bxs) if r else np.zeros(0)
    # Cov(x(i)) = X(i) + P_e of an error orthogonal to the plan (the output-feedback SMPC): b' P_e b per state
    # row, in var1 (the first stage's variance) and subtracted as kx * ve from the later stages' bounds, as
    # ScaledP4.kappas does; zeros with perfect state information
    ve = problem.scaled.error_variance(d.Bx) if r else np.zeros(0)
    if d.state_error_cov is not None:
        var1 = var1 + ve
    arrays: dict[str, tuple[NDArray, str]] = {
        "SDP_A": (s.A, "double"), "SDP_B": (s.B, "double"), "SDP_FWF": (s.FWF, "double"), "SDP_X1": (s.X1, "double"),
        "SDP_Q": (s.Q, "double"), "SDP_R": (s.R, "double"), "SDP_S": (s.S, "double"),
        "SDP_PHI": (s.Phi, "double"), "SDP_GAM": (s.Gam, "double"), "SDP_H": (s.H, "double"),
        "SDP_HL": (np.tril(s.Hc[0].T if not s.Hc[1] else s.Hc[0]), "double"),
        "SDP_FX": (s.Fx, "double"), "SDP_CX": (s.Cx, "double"),
        "SDP_LEV_OFF": (np.array(off), "int"), "SDP_HCC_OFF": (np.array(hoff), "int"),
        "SDP_ROW_KIND": (cat["kind"], "int"), "SDP_ROW_STAGE": (cat["stage"], "int"),
        "SDP_ROW_COEF": (two(cat["coef"], p), "double"), "SDP_ROW_KAP": (cat["kap"], "double"),
        "SDP_ROW_RHS": (cat["rhs"], "double"), "SDP_ROW_PAR": (cat["par"], "int"), "SDP_ROW_PIDX": (cat["pidx"], "int"),
        "SDP_SHIFT": (cat["shift"], "int"), "SDP_CM": (two(cat["C"], N * m), "double"),
        "SDP_EM": (two(cat["E"], n), "double"), "SDP_LT": (two(cat["LT"], N * m), "double"),
        "SDP_HCC": (np.concatenate(hcc) if hoff[-1] else np.zeros(1), "double"),
        "SDP_XMAX": (d.xmax, "double"), "SDP_UMAX": (d.umax, "double"), "SDP_VAR1": (var1, "double"), "SDP_VE": (ve, "double"),
        "SDP_TX": (np.diag(problem.scaled.Tx), "double"), "SDP_TU": (np.diag(problem.scaled.Tu), "double"),
        "SDP_QS": (problem.scaled.Qs, "double"),
    }
    sizes = {"SDP_NX": n, "SDP_NU": m, "SDP_N": N, "SDP_NZ": N * m, "SDP_P": p, "SDP_NRTOT": nrt,
             "SDP_NRMAX": max(1, max(off[i + 1] - off[i] for i in range(len(LEVELS)))), "SDP_NBX": r, "SDP_NCU": sc,
             "SDP_STABILITY": int(d.stability), "SDP_FIRST_EXACT": int(d.first_stage == "exact"),
             "SDP_NLEV": len(LEVELS)}
    return arrays, sizes


def ladder_arrays(ctrl: Any) -> tuple[dict[str, tuple[NDArray, str]], dict[str, int], dict[str, float]]:
    """Algorithm 1's data of a :class:`StochasticMPC` (unscaled model, ISS constants, fallback law)."""
    d = ctrl.problem.primary.data
    lo, hi = ctrl._input_box()
    arrays = {"SDP_AU": (d.A, "double"), "SDP_BU": (d.B, "double"), "SDP_QU": (d.Q, "double"),
              "SDP_RU": (d.R, "double"), "SDP_SU": (d.S, "double"), "SDP_KLQ": (ctrl.K_lq, "double"),
              "SDP_ULO": (np.where(np.isfinite(lo), lo, -1e300), "double"),
              "SDP_UHI": (np.where(np.isfinite(hi), hi, 1e300), "double"),
              "SDP_PX0": (ctrl.sx.probabilities if len(ctrl.sx) else np.zeros(0), "double"),
              "SDP_PU0": (ctrl.su.probabilities if len(ctrl.su) else np.zeros(0), "double")}
    ints = {"SDP_HAS_TERMINAL": int(ctrl.terminal is not None), "SDP_P3_SKIP": int(bool(ctrl.p3_never_feasible)),
            # the C ladder searches by bisection for "guided" too (the same exit codes; Python's guided search
            # starts from the previous sample's answer, smpc.relaxation)
            "SDP_SEARCH_BISECTION": int(ctrl.config.relaxation_search in ("bisection", "guided"))}
    c = ctrl.iss
    floats = {"SDP_MU": ctrl.config.mu, "SDP_C1P": c.C1p, "SDP_C2P": c.C2p, "SDP_LMIN_Q": c.lmin_Q, "SDP_LMAX_P": c.lmax_P}
    return arrays, ints, floats


def sdp_arrays(problem: P4Problem, ctrl: Any = None, options: SDPCodegenOptions = SDPCodegenOptions(),
               data_name: str = SDP_DATA_NAME) -> tuple[str, str]:
    """Text of ``sdp_data.h`` and ``sdp_data.c`` for ``problem`` (and the ladder of ``ctrl``, a
    :class:`StochasticMPC` whose primary problem it is; None: the solver alone). ``data_name`` is the C
    symbol of the problem; another than :data:`SDP_DATA_NAME` lets the file be compiled beside a
    bundle's own ``sdp_data.c`` (the same ``sdp_data.h``: the same sizes)."""
    if not isinstance(data_name, str) or not data_name.isidentifier() or not data_name.isascii():
        raise ValidationError("data_name", f"expected a C identifier, got {data_name!r}")
    d = problem.data
    r, sc = problem.scaled.Bxs.shape[0], problem.scaled.Cus.shape[0]
    px = ctrl.sx.probabilities if ctrl is not None and r else np.full(r, 0.5)
    pu = ctrl.su.probabilities if ctrl is not None and sc else np.full(sc, 0.5)
    arrays, ints = solver_arrays(problem, np.asarray(px, float), np.asarray(pu, float))
    floats = {"SDP_EPS": d.eps, "SDP_COST_SCALE": problem.scaled.cost_scale, "SDP_CAND_MARGIN": structured.CAND_MARGIN,
              "SDP_CERT_START": structured.CERT_START, "SDP_CERT_GROWTH": structured.CERT_GROWTH, "SDP_STAB_MARGIN": structured.STAB_MARGIN}
    ints.update(SDP_MAX_ITER=options.max_iter, SDP_LS_ITER=options.line_search,
                SDP_LS_SHORT=options.line_search_short, SDP_BOXQP_ITER=options.box_qp_iter,
                SDP_HAS_LADDER=int(ctrl is not None))
    if ctrl is not None:
        if ctrl.problem.primary is not problem:
            raise ValidationError("ctrl", "the problem must be ctrl.problem.primary")
        la, li, lf = ladder_arrays(ctrl)
        arrays.update(la)
        ints.update(li)
        floats.update(lf)
    fixed = {}
    for name, (a, ctype) in arrays.items():
        a = np.asarray(a)
        fixed[name] = (np.zeros((1, max(1, a.shape[1]))) if a.ndim == 2 and a.shape[0] == 0 else a, ctype)
    return _render(ints, floats, fixed, data_name)


def _scalar(name: str, v: float) -> str:
    r = repr(float(v))
    if r in ("inf", "-inf", "nan"):
        raise ValidationError(name, f"non-finite value {r} cannot be exported")
    return r


def _render(ints: dict[str, int], floats: dict[str, float], arrays: dict[str, tuple[NDArray, str]],
            data_name: str) -> tuple[str, str]:
    """``sdp_data.h`` (the compiled sizes) and ``sdp_data.c`` (file-static arrays and the data struct
    ``data_name`` pointing at them; a field the bundle lacks, the ladder's without a controller, is NULL)."""
    hdr, _ = render_data("rt/sdp_codegen.py: the structured P4 solver's sizes", "sdp_data",
                         {k: int(ints[k]) for k in SDP_SIZE_MACROS}, {}, {})
    _, body = render_data("rt/sdp_codegen.py", "sdp_data", {}, {}, arrays)
    lines = body.split("\n")
    defs = [i for i, line in enumerate(lines) if line.startswith("const ")]
    if len(defs) != len(arrays) or lines[1] != '#include "sdp_data.h"':
        raise RuntimeError(f"unexpected render_data output: {len(defs)} definitions of {len(arrays)} arrays")
    for i in defs:
        lines[i] = "static " + lines[i]
    lines[1] = '#include "smpc_sdp.h"'
    fields = [f"    .{f} = {int(ints[m])}," for f, m in _INT_FIELDS.items() if m in ints]
    fields += [f"    .{f} = {_scalar(m, floats[m])}," for f, m in _FLOAT_FIELDS.items() if m in floats]
    fields += [f"    .{f} = SDP_{f}," for f in _ARRAY_FIELDS if f"SDP_{f}" in arrays]
    struct = [f"const smpc_sdp_data_t {data_name} = {{", *fields, "};", ""]
    return hdr, "\n".join(lines).rstrip("\n") + "\n\n" + "\n".join(struct)


def generate_sdp_bundle(problem: P4Problem, out: str | Path, ctrl: Any = None,
                        options: SDPCodegenOptions = SDPCodegenOptions()) -> Path:
    """Write the structured solver's bundle for ``problem`` (and Algorithm 1 of ``ctrl``) into ``out``."""
    if not isinstance(problem, P4Problem):
        raise ValidationError("problem", f"expected a P4Problem, got {type(problem).__name__}")
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    hdr, src = sdp_arrays(problem, ctrl, options)
    (outp / "sdp_data.h").write_text(hdr)
    (outp / "sdp_data.c").write_text(src)
    for name in SDP_TEMPLATE_FILES:
        shutil.copyfile(TEMPLATE_DIR / name, outp / name)
    info = {"n": problem.data.n, "m": problem.data.m, "N": problem.data.N, "ladder": ctrl is not None,
            "options": options.__dict__, "sdp_data_sha256": hashlib.sha256((hdr + src).encode()).hexdigest()}
    (outp / "sdp_bundle.json").write_text(json.dumps(info, indent=2))
    return outp


def compile_sdp_shared(bundle: str | Path, out: str | Path | None = None) -> Path:
    """``libsmpc_sdp.so`` from the bundle (``gcc -O2 -Wall -Wextra -Werror -std=c11 -fPIC -shared``)."""
    return compile_sources(bundle, SDP_SOURCES, Path(out) if out is not None else Path(bundle) / "libsmpc_sdp.so")
