"""ctypes binding of a generated C bundle: the very code the rig runs, callable from Python.

:func:`compile_shared` builds ``libsmpc_ctrl.so`` from the bundle's sources with the same flags
as its Makefile (``gcc -O2 -Wall -Wextra -Werror -std=c11 -fPIC -shared``); :class:`CController`
loads it. The C library keeps its solver work arrays and the controller state in static /
caller-owned memory, so one loaded library serves one controller at a time (not thread-safe).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from smpc.errors import SMPCError, ValidationError

__all__ = ["CFLAGS", "BuildError", "c_compiler", "compile_shared", "compile_sources", "load_private", "CStep", "CController", "QP_STATUS_NAMES"]

CFLAGS = ("-O2", "-Wall", "-Wextra", "-Werror", "-std=c11", "-D_POSIX_C_SOURCE=200809L")
LIB_SOURCES = ("problem_data.c", "smpc_qp.c", "smpc_ctrl.c", "smpc_batch.c")
#: smpc_qp.h status codes
QP_STATUS_NAMES = {0: "optimal", 1: "infeasible", 2: "max_iterations", 3: "nonfinite"}


class BuildError(SMPCError):
    """The C compiler is missing or the bundle did not compile (the message holds its output)."""


def c_compiler() -> str:
    """The C compiler to use: ``$CC``, else ``gcc``, else ``cc`` (:class:`BuildError` when there is none)."""
    cc = os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")
    if not cc:
        raise BuildError("no C compiler found (gcc or $CC)")
    return cc


def compile_shared(bundle: str | Path, out: str | Path | None = None) -> Path:
    """Compile the bundle's controller sources into a shared library.

    Parameters
    ----------
    bundle : path
        Directory written by :func:`rt.codegen.generate_bundle`.
    out : path, optional
        Library path (default ``bundle/libsmpc_ctrl.so``).

    Raises
    ------
    BuildError
        No compiler, or a compiler error/warning (``-Werror``).
    """
    return compile_sources(bundle, LIB_SOURCES, Path(out) if out is not None else Path(bundle) / "libsmpc_ctrl.so")


def compile_sources(bundle: str | Path, sources: tuple[str, ...], lib: Path) -> Path:
    """``sources`` of ``bundle`` into the shared library ``lib`` with :data:`CFLAGS` (BuildError on any
    compiler message: ``-Werror``)."""
    b = Path(bundle)
    missing = [s for s in sources if not (b / s).is_file()]
    if missing:
        raise ValidationError("bundle", f"{b} lacks {missing}: generate the bundle first")
    cmd = [c_compiler(), *CFLAGS, "-fPIC", "-shared", "-o", str(lib), *[str(b / s) for s in sources], "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0 or proc.stderr.strip():
        raise BuildError(f"compilation failed ({' '.join(cmd)}):\n{proc.stderr}")
    return lib


def load_private(library: str | Path, prefix: str) -> tuple[tempfile.TemporaryDirectory, ctypes.CDLL]:
    """A private copy of ``library`` loaded (dlopen of the same path returns the same handle, whose
    static state would be shared): the temporary directory (keep it alive) and the library."""
    src = Path(library)
    if not src.is_file():
        raise ValidationError("library", f"{src} does not exist")
    tmp = tempfile.TemporaryDirectory(prefix=prefix)
    path = Path(tmp.name) / src.name
    shutil.copyfile(src, path)
    return tmp, ctypes.CDLL(str(path))


class _Step(ctypes.Structure):
    pass


def _step_struct(nu: int, nv: int, nx: int) -> type[ctypes.Structure]:
    class Step(ctypes.Structure):
        _fields_ = [("u", ctypes.c_double * nu), ("z", ctypes.c_double * nv), ("xhat", ctypes.c_double * nx),
                    ("qp_status", ctypes.c_int), ("exit_code", ctypes.c_int), ("level", ctypes.c_int),
                    ("iterations", ctypes.c_int), ("certified", ctypes.c_int), ("safety", ctypes.c_int)]
    return Step


class _Ctrl(ctypes.Structure):
    pass


def _ctrl_struct(nx: int, nu: int, nv: int) -> type[ctypes.Structure]:
    class Ctrl(ctypes.Structure):
        _fields_ = [("xhat", ctypes.c_double * nx), ("u_prev", ctypes.c_double * nu), ("initialized", ctypes.c_int),
                    ("bad_count", ctypes.c_int), ("fail_count", ctypes.c_int), ("latched", ctypes.c_int),
                    ("warm_n", ctypes.c_int), ("warm_rows", ctypes.c_int * nv)]
    return Ctrl


@dataclass(frozen=True)
class CStep:
    """One answer of the C controller.

    Attributes
    ----------
    u : (nu,) array
        Command [N m] (clamped, finite).
    z : (nv,) array
        QP solution (zeros when no level solved).
    xhat : (nx,) array
        State estimate used.
    qp_status : int
        Last QP status (:data:`QP_STATUS_NAMES`).
    exit_code : int
        0, 1, 3, 4 (ladder level), 7 (saturated LQR), 8 (safe state).
    level : int
        Ladder level used, -1 for none.
    iterations : int
        QP iterations over the levels tried.
    safety : int
        ``SMPC_SAFE_*`` flags (:mod:`rt.safety`).
    certified : int
        Levels skipped because a stored Farkas certificate proved them infeasible at this state.
    """

    u: NDArray[np.float64]
    z: NDArray[np.float64]
    xhat: NDArray[np.float64]
    qp_status: int
    exit_code: int
    level: int
    iterations: int
    safety: int
    certified: int = 0


class CController:
    """The compiled controller of a bundle.

    Parameters
    ----------
    library : path
        ``libsmpc_ctrl.so`` from :func:`compile_shared` (each instance loads its own copy, so
        two controllers do not share the C library's static state).
    """

    def __init__(self, library: str | Path) -> None:
        self._tmp, self.lib = load_private(library, "smpc_ctrl_")  # own statics per controller
        dims = [ctypes.c_int() for _ in range(6)]
        self.lib.smpc_dims(*[ctypes.byref(d) for d in dims])
        self.nx, self.nu, self.ny, self.nv, self.nc, self.nlevels = (d.value for d in dims)
        self._Step = _step_struct(self.nu, self.nv, self.nx)
        self._Ctrl = _ctrl_struct(self.nx, self.nu, self.nv)
        if self.lib.smpc_sizeof_step() != ctypes.sizeof(self._Step) or self.lib.smpc_sizeof_ctrl() != ctypes.sizeof(self._Ctrl):
            raise BuildError("the library's struct layout differs from the binding's")
        dbl = ctypes.POINTER(ctypes.c_double)
        self.lib.smpc_ctrl_step.argtypes = [ctypes.POINTER(self._Ctrl), dbl, ctypes.c_int, ctypes.POINTER(self._Step)]
        self.lib.smpc_ctrl_reset.argtypes = [ctypes.POINTER(self._Ctrl)]
        ip = ctypes.POINTER(ctypes.c_int)
        self.lib.smpc_warm_shift.argtypes = [ip]
        self._state = self._Ctrl()
        self._out = self._Step()
        self._x = (ctypes.c_double * self.nx)()
        self._y = (ctypes.c_double * self.ny)()
        # the solves: void* prototypes called with plain addresses (about half the ctypes overhead
        # of typed pointers, which matters for the timed calls: the clock brackets the call alone)
        vp = ctypes.c_void_p
        proto2, proto3 = ctypes.CFUNCTYPE(ctypes.c_int, vp, vp), ctypes.CFUNCTYPE(ctypes.c_int, vp, vp, vp)
        self._raw_solve = proto2(("smpc_solve_state", self.lib))
        self._raw_warm = proto3(("smpc_solve_state_warm", self.lib))
        self._raw_next = proto3(("smpc_solve_state_next", self.lib))
        self._xa, self._oa = ctypes.addressof(self._x), ctypes.addressof(self._out)
        self.reset()

    def reset(self) -> None:
        """Forget the estimate, the counters and the latched safe state."""
        self.lib.smpc_ctrl_reset(ctypes.byref(self._state))

    def _result(self) -> CStep:
        o = self._out
        return CStep(np.array(o.u[:]), np.array(o.z[:]), np.array(o.xhat[:]), o.qp_status, o.exit_code, o.level,
                     o.iterations, o.safety, o.certified)

    def certificates(self, on: bool | None = None, *, reset: bool = False) -> bool:
        """The Farkas-certificate cache of infeasible levels (:mod:`rt.codegen`, ``certificates``).

        ``on``: switch the test and the storing on or off (``None``: leave it); ``reset``: forget
        every stored certificate. Returns whether the cache is on (after the call)."""
        if reset:
            self.lib.smpc_cert_reset()
        self.lib.smpc_cert_enable(-1 if on is None else int(bool(on)))
        return bool(self.lib.smpc_cert_enable(-1))

    def offline_certificates(self, on: bool | None = None) -> bool:
        """The offline certificates compiled into the bundle (``SMPC_CERT0_*``, :mod:`rt.certificates`).

        ``on``: test them or not (``None``: leave it; on by default). Returns whether they are
        tested (after the call)."""
        fn = getattr(self.lib, "smpc_cert_offline_enable", None)
        if fn is None:
            raise BuildError("the library has no offline certificates: rebuild the bundle")
        fn(-1 if on is None else int(bool(on)))
        return bool(fn(-1))

    def offline_certificate_count(self, level: int) -> int:
        """Offline certificates of level ``level`` (-1 for a level that does not exist)."""
        fn = getattr(self.lib, "smpc_cert_offline_count", None)
        if fn is None:
            raise BuildError("the library has no offline certificates: rebuild the bundle")
        return int(fn(int(level)))

    def certificate_count(self, level: int) -> int:
        """Certificates level ``level`` holds (-1 for a level that does not exist)."""
        return int(self.lib.smpc_cert_count(int(level)))

    def solve_state(self, x: ArrayLike) -> CStep:
        """QP ladder and fallback at the state ``x`` (no estimator, no latching)."""
        xv = np.asarray(x, dtype=float).reshape(-1)
        if xv.shape != (self.nx,):
            raise ValidationError("x", f"expected {self.nx} values, got shape {np.shape(x)}")
        self._x[:] = xv.tolist()
        self._raw_solve(self._xa, self._oa)
        return self._result()

    def solve_state_timed(self, x: ArrayLike) -> tuple[CStep, float]:
        """:meth:`solve_state` and the time of the C call alone [s].

        The clock (``time.perf_counter_ns``) brackets only the ctypes call of
        ``smpc_solve_state`` (argument conversion and the result's copy are outside it), so the
        figure is the C ladder plus the ctypes call overhead (about 0.5 us: a void* prototype
        called with plain addresses).
        """
        xv = np.asarray(x, dtype=float).reshape(-1)
        if xv.shape != (self.nx,):
            raise ValidationError("x", f"expected {self.nx} values, got shape {np.shape(x)}")
        self._x[:] = xv.tolist()
        fn, xa, oa = self._raw_solve, self._xa, self._oa
        t0 = time.perf_counter_ns()
        fn(xa, oa)
        dt = time.perf_counter_ns() - t0
        return self._result(), dt / 1e9

    def solve_state_warm_timed(self, x: ArrayLike, warm: NDArray[np.int32], *, shift: bool = True
                               ) -> tuple[CStep, float]:
        """:meth:`solve_state_timed` from a warm start, as the rig's loop solves its next sample.

        Parameters
        ----------
        x : (nx,) array
            State estimate.
        warm : (warm_width,) int32 array
            The working set (:meth:`new_warm` ``(1)[0]`` for a cold start), updated in place with
            the active rows of the level that solved.
        shift : bool
            Move the warm start one prediction step on first, as between two samples
            (``smpc_solve_state_next`` = ``smpc_warm_shift`` + ``smpc_solve_state_warm``, one call);
            False: ``smpc_solve_state_warm`` alone.

        Returns
        -------
        (CStep, float)
            The answer and the seconds of the C call plus the ctypes overhead (about 0.5 us).
        """
        xv = np.asarray(x, dtype=float).reshape(-1)
        if xv.shape != (self.nx,):
            raise ValidationError("x", f"expected {self.nx} values, got shape {np.shape(x)}")
        if (not isinstance(warm, np.ndarray) or warm.dtype != np.int32 or not warm.flags.c_contiguous
                or warm.shape != (self.warm_width,)):
            raise ValidationError("warm", f"expected a C-contiguous int32 array of shape ({self.warm_width},), got "
                                          f"{getattr(warm, 'dtype', type(warm))} {np.shape(warm)}")
        self._x[:] = xv.tolist()
        wa = int(warm.ctypes.data)
        fn = self._raw_next if shift else self._raw_warm
        xa, oa = self._xa, self._oa
        t0 = time.perf_counter_ns()
        fn(xa, wa, oa)
        dt = time.perf_counter_ns() - t0
        return self._result(), dt / 1e9

    def solve_state_batch(self, X: ArrayLike, warm: NDArray[np.int32] | None = None
                          ) -> tuple[NDArray[np.float64], NDArray[np.int32], NDArray[np.int32], NDArray[np.int32]]:
        """:meth:`solve_state` for many states in one C call (``smpc_solve_state_batch``).

        Parameters
        ----------
        X : (nb, nx) array
            States (any finite or non-finite values; a non-finite row gets the safe answer, exit 8).
        warm : (nb, warm_width) int32 array, optional
            One warm start per state (:meth:`new_warm`), updated in place with the active set that
            solved (``smpc_solve_state_batch_warm``); the answers equal the cold ones to round-off.

        Returns
        -------
        U : (nb, nu) array
            Commands [N m], clamped and finite.
        exit_code, qp_status, iterations : (nb,) int32 arrays
            Per state, as in :class:`CStep`.
        """
        Xv = np.ascontiguousarray(np.asarray(X, dtype=np.float64))
        if Xv.ndim != 2 or Xv.shape[1] != self.nx:
            raise ValidationError("X", f"expected shape (nb, {self.nx}), got {np.shape(X)}")
        fn = getattr(self.lib, "smpc_solve_state_batch", None)
        if fn is None:
            raise BuildError("the library has no smpc_solve_state_batch: rebuild the bundle")
        nb = Xv.shape[0]
        U = np.empty((nb, self.nu))
        code = np.empty(nb, dtype=np.int32)
        qps = np.empty(nb, dtype=np.int32)
        its = np.empty(nb, dtype=np.int32)
        dbl, ip = ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int)
        if warm is None:
            fn(ctypes.c_int(nb), Xv.ctypes.data_as(dbl), U.ctypes.data_as(dbl), code.ctypes.data_as(ip),
               qps.ctypes.data_as(ip), its.ctypes.data_as(ip))
        else:
            wfn = getattr(self.lib, "smpc_solve_state_batch_warm", None)
            if wfn is None:
                raise BuildError("the library has no smpc_solve_state_batch_warm: rebuild the bundle")
            if (not isinstance(warm, np.ndarray) or warm.dtype != np.int32 or not warm.flags.c_contiguous
                    or warm.shape != (nb, self.warm_width)):
                raise ValidationError("warm", f"expected a C-contiguous int32 array of shape ({nb}, {self.warm_width}) "
                                              "(see new_warm), got "
                                              f"{getattr(warm, 'dtype', type(warm))} {np.shape(warm)}")
            wfn(ctypes.c_int(nb), Xv.ctypes.data_as(dbl), warm.ctypes.data_as(ip), U.ctypes.data_as(dbl),
                code.ctypes.data_as(ip), qps.ctypes.data_as(ip), its.ctypes.data_as(ip))
        return U, code, qps, its

    @property
    def warm_width(self) -> int:
        """Ints per warm-start row (``1 + nv``: the count, then the active rows)."""
        fn = getattr(self.lib, "smpc_warm_width", None)
        if fn is None:
            raise BuildError("the library has no warm start: rebuild the bundle")
        return int(fn())

    def new_warm(self, nb: int) -> NDArray[np.int32]:
        """Cold warm-start rows for ``nb`` independent sequences (runs) of :meth:`solve_state_batch`."""
        return np.zeros((int(nb), self.warm_width), dtype=np.int32)

    def step(self, y: ArrayLike, fresh: bool = True) -> CStep:
        """One sample of the full controller (estimate, QP, fallback, clamp, safety)."""
        yv = np.asarray(y, dtype=float).reshape(-1)
        if yv.shape != (self.ny,):
            raise ValidationError("y", f"expected {self.ny} values, got shape {np.shape(y)}")
        self._y[:] = yv.tolist()
        self.lib.smpc_ctrl_step(ctypes.byref(self._state), self._y, int(bool(fresh)), ctypes.byref(self._out))
        return self._result()

    @property
    def latched(self) -> bool:
        """True when the safe state is latched."""
        return bool(self._state.latched)
