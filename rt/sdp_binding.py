"""ctypes binding of the C structured P4 solver and its Algorithm 1 (:mod:`rt.sdp_codegen`).

:class:`CStructuredSDP` is one instance of the compiled solver: it owns a C capsule
(``smpc_sdp_ctrl_create``, or ``smpc_sdp_create`` for a bundle without the ladder) holding the work
arrays, warm starts and stability memory, freed with the object. A library is loaded once per file
content (a private copy: a rewritten file at the same path is a new library) and shared by its
instances, which share nothing else; ``data`` names the problem (the bundle's own,
:data:`rt.sdp_codegen.SDP_DATA_NAME`, or another compiled into the library). It exposes one level solve
(:meth:`~CStructuredSDP.solve_level`, the counterpart of :meth:`smpc.sdp.structured.StructuredP4.solve`)
and one controller sample (:meth:`~CStructuredSDP.step`, the counterpart of
:meth:`smpc.stochastic.StochasticMPC.step`).
"""

from __future__ import annotations

import ctypes
import hashlib
import tempfile
import threading
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rt.binding import BuildError, load_private
from smpc.errors import ValidationError

__all__ = ["CStructuredSDP", "SDPLevelResult", "SDPStep", "SDP_STATUS_NAMES", "LOG_MAX"]

#: smpc_sdp.h status codes
SDP_STATUS_NAMES = {0: "solved", 1: "infeasible", 2: "unknown", 3: "max_iterations", 4: "nonfinite"}
LOG_MAX = 64  # SMPC_SDP_LOG_MAX

#: loaded libraries by content hash: (the private copy's directory, kept alive, and the library)
_LIBRARIES: dict[str, tuple[tempfile.TemporaryDirectory, ctypes.CDLL]] = {}
_LIBRARIES_LOCK = threading.Lock()


def _library(path: str | Path) -> ctypes.CDLL:
    """The library at ``path``, loaded once per content (a private copy, as :func:`rt.binding.load_private`:
    dlopen of a path already loaded returns the old handle even when the file was rewritten)."""
    src = Path(path)
    if not src.is_file():
        raise ValidationError("library", f"{src} does not exist")
    key = hashlib.sha256(src.read_bytes()).hexdigest()
    with _LIBRARIES_LOCK:
        if key not in _LIBRARIES:
            _LIBRARIES[key] = load_private(src, "smpc_sdp_")
        return _LIBRARIES[key][1]


def _declare(lib: ctypes.CDLL) -> None:
    """Prototypes of the capsule functions (pointers must not pass as int)."""
    vp, i = ctypes.c_void_p, ctypes.c_int
    for name, res, args in (("smpc_sdp_create", vp, [vp]), ("smpc_sdp_free", None, [vp]),
                            ("smpc_sdp_ctrl_create", vp, [vp]), ("smpc_sdp_ctrl_free", None, [vp]),
                            ("smpc_sdp_ctrl_solver", vp, [vp]), ("smpc_sdp_data_has_ladder", i, [vp]),
                            ("smpc_sdp_reset", None, [vp]), ("smpc_sdp_ctrl_reset", None, [vp]),
                            ("smpc_sdp_set_max_iter", i, [vp, i]), ("smpc_sdp_rows", i, [vp, i, vp, vp, vp, vp])):
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args


def _result_struct(n: int, m: int, N: int, nrmax: int) -> type[ctypes.Structure]:
    d = ctypes.c_double

    class Result(ctypes.Structure):
        _fields_ = [("status", ctypes.c_int), ("reason", ctypes.c_int), ("iterations", ctypes.c_int),
                    ("evaluations", ctypes.c_int), ("nr", ctypes.c_int), ("u", d * (N * m)),
                    ("xbar", d * ((N + 1) * n)), ("K", d * (N * m * n)), ("X", d * ((N + 1) * n * n)),
                    ("lam", d * nrmax), ("sigma", d), ("primal", d), ("dual", d), ("mean", d),
                    ("max_residual", d), ("cert_value", d)]
    return Result


def _step_struct(m: int) -> type[ctypes.Structure]:
    d, i = ctypes.c_double, ctypes.c_int

    class Step(ctypes.Structure):
        _fields_ = [("u", d * m), ("bound", d), ("mean_cost", d), ("pmin", d), ("solve_ns", d), ("exit_code", i),
                    ("level", i), ("solves", i), ("unknown", i), ("iterations", i), ("evaluations", i), ("nlog", i),
                    ("log_level", i * LOG_MAX), ("log_status", i * LOG_MAX), ("log_pmin", d * LOG_MAX)]
    return Step


@dataclass(frozen=True)
class SDPLevelResult:
    """One level solve (scaled coordinates, as :class:`smpc.sdp.structured.StructuredResult`).

    ``status`` is a :data:`SDP_STATUS_NAMES` value; ``u`` (N, m), ``xbar`` (N+1, n), ``K`` (N, m, n),
    ``X`` (N+1, n, n) are zero unless solved; ``lam`` (nr,) the row multipliers."""

    status: str
    reason: int
    iterations: int
    evaluations: int
    u: NDArray[np.float64]
    xbar: NDArray[np.float64]
    K: NDArray[np.float64]
    X: NDArray[np.float64]
    lam: NDArray[np.float64]
    sigma: float
    primal: float
    dual: float
    mean: float
    max_residual: float
    cert_value: float


@dataclass(frozen=True)
class SDPStep:
    """One Algorithm 1 sample of the C controller.

    ``u`` (m,) [model units], ``exit_code`` (0-6 Table 6.1, 7 FAILED, 8 non-finite state),
    ``level`` (C level index, -1: none), ``bound`` the stability bound, ``mean_cost`` V of the plan,
    ``solves``, ``unknown``, ``iterations``, ``evaluations``, ``log`` ``(level, status, min p)`` per
    solve, ``solve_s`` the time inside C [s]."""

    u: NDArray[np.float64]
    exit_code: int
    level: int
    bound: float
    mean_cost: float
    pmin: float
    solves: int
    unknown: int
    iterations: int
    evaluations: int
    log: tuple[tuple[int, int, float], ...]
    solve_s: float


class CStructuredSDP:
    """The compiled structured solver (and Algorithm 1, when the bundle has the ladder).

    Parameters
    ----------
    library : path
        ``libsmpc_sdp.so`` from :func:`rt.sdp_codegen.compile_sdp_shared`.
    data : str
        The C symbol of the problem (``const smpc_sdp_data_t``) in the library: the bundle's own
        (:data:`rt.sdp_codegen.SDP_DATA_NAME`) or another compiled into it
        (:func:`rt.sdp_codegen.sdp_arrays` with ``data_name``; the same sizes).
    """

    def __init__(self, library: str | Path, data: str = "smpc_sdp_data") -> None:
        self.lib = lib = _library(library)
        _declare(lib)
        try:
            self._data = ctypes.addressof(ctypes.c_char.in_dll(lib, data))
        except (ValueError, TypeError) as exc:
            raise ValidationError("data", f"the library has no problem named {data!r}") from exc
        dims = [ctypes.c_int() for _ in range(6)]
        self.nlev = lib.smpc_sdp_dims(*[ctypes.byref(v) for v in dims])
        self.n, self.m, self.N, self.nrmax, self.nbx, self.ncu = (v.value for v in dims)
        self._Res = _result_struct(self.n, self.m, self.N, self.nrmax)
        if lib.smpc_sdp_sizeof_result() != ctypes.sizeof(self._Res):
            raise BuildError("the library's result layout differs from the binding's")
        self._res = self._Res()
        self._Step = _step_struct(self.m)
        if lib.smpc_sdp_sizeof_step() != ctypes.sizeof(self._Step):
            raise BuildError("the library's step layout differs from the binding's")
        self.has_ladder = bool(lib.smpc_sdp_data_has_ladder(self._data))
        create, free = ((lib.smpc_sdp_ctrl_create, lib.smpc_sdp_ctrl_free) if self.has_ladder
                        else (lib.smpc_sdp_create, lib.smpc_sdp_free))
        cap = create(self._data)
        if not cap:
            raise BuildError(f"the problem {data!r} does not fit the library's sizes (or out of memory)")
        self._cap = cap
        self._solver = lib.smpc_sdp_ctrl_solver(cap) if self.has_ladder else cap
        self._finalizer = weakref.finalize(self, free, cap)
        self._step = self._Step()
        self._x = (ctypes.c_double * self.n)()
        self._px = (ctypes.c_double * max(1, self.nbx))()
        self._pu = (ctypes.c_double * max(1, self.ncu))()
        vp = ctypes.c_void_p
        self._raw_solve = ctypes.CFUNCTYPE(ctypes.c_int, vp, ctypes.c_int, vp, vp, vp, ctypes.c_double, vp)(
            ("smpc_sdp_solve", lib))
        self._raw_step = ctypes.CFUNCTYPE(ctypes.c_int, vp, vp, vp)(("smpc_sdp_ctrl_step", lib))
        self._xa, self._sa = ctypes.addressof(self._x), ctypes.addressof(self._step)

    def close(self) -> None:
        """Free the C instance now (else when the object is collected); the object is unusable after."""
        self._finalizer()

    # ------------------------------------------------------------------ one level
    def _set_state(self, x: ArrayLike) -> None:
        xv = np.asarray(x, dtype=float).reshape(-1)
        if xv.shape != (self.n,):
            raise ValidationError("x", f"expected {self.n} values, got shape {np.shape(x)}")
        self._x[:] = xv.tolist()

    def _set_probabilities(self, px: ArrayLike, pu: ArrayLike) -> None:
        pxv, puv = np.asarray(px, dtype=float).reshape(-1), np.asarray(pu, dtype=float).reshape(-1)
        if pxv.shape != (self.nbx,) or puv.shape != (self.ncu,):
            raise ValidationError("px", f"expected {self.nbx} state and {self.ncu} input probabilities, got "
                                        f"{pxv.size} and {puv.size}")
        if self.nbx:
            self._px[:] = pxv.tolist()
        if self.ncu:
            self._pu[:] = puv.tolist()

    def solve_level(self, level: int, xs: ArrayLike, px: ArrayLike, pu: ArrayLike, stab: float) -> SDPLevelResult:
        """``smpc_sdp_solve`` on this instance: level index (:data:`rt.sdp_codegen.LEVELS`), scaled state ``xs``, the
        stability right side as :meth:`StructuredP4.solve` takes it."""
        self._set_state(xs)
        self._set_probabilities(px, pu)
        r = self._res
        self._raw_solve(self._live(), int(level), self._xa, ctypes.addressof(self._px), ctypes.addressof(self._pu),
                        float(stab), ctypes.addressof(r))
        n, m, N, nr = self.n, self.m, self.N, r.nr
        return SDPLevelResult(SDP_STATUS_NAMES.get(r.status, str(r.status)), r.reason, r.iterations, r.evaluations,
                              np.array(r.u[:]).reshape(N, m), np.array(r.xbar[:]).reshape(N + 1, n),
                              np.array(r.K[:]).reshape(N, m, n), np.array(r.X[:]).reshape(N + 1, n, n),
                              np.array(r.lam[:nr]), r.sigma, r.primal, r.dual, r.mean, r.max_residual, r.cert_value)

    def rows(self, level: int, px: ArrayLike, pu: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``smpc_sdp_rows``: the level's slopes and right sides for ``px``, ``pu``."""
        self._set_probabilities(px, pu)
        k, r = np.zeros(self.nrmax), np.zeros(self.nrmax)
        nr = self.lib.smpc_sdp_rows(self._live(), int(level), ctypes.addressof(self._px), ctypes.addressof(self._pu),
                                    k.ctypes.data, r.ctypes.data)
        if nr < 0:
            raise ValidationError("level", f"expected 0..{self.nlev - 1}, got {level}")
        return k[:nr], r[:nr]

    def reset_warm(self) -> None:
        """Forget every level's warm start."""
        self.lib.smpc_sdp_reset(self._live())

    def set_max_iter(self, cap: int) -> int:
        """Newton cap at run time (<= 0: the compiled one); returns the cap before."""
        return int(self.lib.smpc_sdp_set_max_iter(self._live(), int(cap)))

    # ------------------------------------------------------------------ Algorithm 1
    def _live(self, ladder: bool = False) -> int:
        """The solver's (or, ``ladder``, the controller's) C pointer; BuildError once closed or without
        the ladder."""
        if not self._finalizer.alive:
            raise BuildError("the instance was closed")
        if ladder and not self.has_ladder:
            raise BuildError("the bundle was generated without a StochasticMPC: no Algorithm 1")
        return self._cap if ladder else self._solver

    def reset(self) -> None:
        """Forget the stability memory (the warm starts stay, as in StochasticMPC.reset)."""
        self.lib.smpc_sdp_ctrl_reset(self._live(True))

    def step_timed(self, x: ArrayLike) -> tuple[SDPStep, float]:
        """One Algorithm 1 sample at the state ``x`` and the seconds of the ctypes call (the clock
        brackets only the call of ``smpc_sdp_ctrl_step`` through a void* prototype)."""
        cap = self._live(True)
        self._set_state(x)
        fn, xa, sa = self._raw_step, self._xa, self._sa
        t0 = time.perf_counter_ns()
        fn(cap, xa, sa)
        dt = time.perf_counter_ns() - t0
        s = self._step
        log = tuple((s.log_level[i], s.log_status[i], s.log_pmin[i]) for i in range(min(s.nlog, LOG_MAX)))
        out = SDPStep(np.array(s.u[:]), s.exit_code, s.level, s.bound, s.mean_cost, s.pmin, s.solves, s.unknown,
                      s.iterations, s.evaluations, log, s.solve_ns / 1e9)
        return out, dt / 1e9

    def step(self, x: ArrayLike) -> SDPStep:
        """One Algorithm 1 sample at the state ``x`` (model units)."""
        return self.step_timed(x)[0]
