"""The offline-tightened QP SMPC through its compiled C ladder, as a controller for studies.

:class:`CompiledTightenedSMPC` wraps a :class:`smpc.tightened.TightenedSMPC`: its QP data are
exported with :func:`rt.codegen.generate_bundle` and compiled with
:func:`rt.binding.compile_shared` (the very sources the rig's bundle is built from), and each
step calls ``smpc_solve_state`` through ctypes. It is a :class:`smpc.controllers.Controller`
(per-run loop, process pool) and a :class:`smpc.montecarlo.batch.BatchPolicy`: the Monte Carlo
``batch`` runner hands it every run's state of a time step in one call
(``smpc_solve_state_batch``, a loop in C).

Compiled libraries are cached by the SHA-256 of the exported problem data (and of the C sources) in
``$SMPC_CACHE_DIR`` (default ``~/.cache/smpc/bundles``), written to a temporary directory and
renamed into place, so concurrent workers never see a half-written library.

Exit codes and statuses: ladder levels 0, 1, 3, 4 -> ``OPTIMAL``; 7 (saturated LQR law, no level
solved) -> ``INFEASIBLE`` (or ``MAX_ITERATIONS`` when the cap stopped the last level); 8 (the
state was not finite: zero torque) -> ``ERROR``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from rt.binding import LIB_SOURCES, CController, compile_shared
from rt.codegen import TEMPLATE_FILES, CodegenOptions, generate_bundle, shift_map
from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.kalman import steady_state_kalman
from smpc.montecarlo.batch import STATUS_INDEX, BatchAnswer
from smpc.tightened import TightenedSMPC

__all__ = ["CompiledTightenedSMPC", "cache_dir", "cached_library"]

_OPT, _INF, _MAXIT, _ERR = (STATUS_INDEX[s] for s in (SolverStatus.OPTIMAL, SolverStatus.INFEASIBLE,
                                                       SolverStatus.MAX_ITERATIONS, SolverStatus.ERROR))
_QP_MAXIT = 2  # smpc_qp.h: SMPC_QP_MAXITER


def cache_dir() -> Path:
    """Where compiled bundles are kept (``$SMPC_CACHE_DIR`` or ``~/.cache/smpc/bundles``)."""
    env = os.environ.get("SMPC_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "smpc" / "bundles"


def cached_library(generate: Callable[[Path], str], sources: Sequence[str], compile_lib: Callable[[Path], Path],
                   libname: str, options: dict[str, Any]) -> Path:
    """Generate a bundle, compile it (or reuse the cache's copy) and return the shared library's path.

    ``generate(tmp)`` writes the bundle into ``tmp`` and returns the SHA-256 of its problem data; the
    cache key adds ``options`` and the bytes of ``sources`` (a changed template rebuilds). The library is
    compiled in a temporary directory and renamed into place: concurrent workers never see half of it.
    """
    root = cache_dir()
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".build_", dir=root))
    try:
        data_sha = generate(tmp)
        h = hashlib.sha256(json.dumps(options, sort_keys=True).encode())
        for name in sources:
            h.update((tmp / name).read_bytes())
        final = root / f"{data_sha[:20]}_{h.hexdigest()[:12]}"
        lib = final / libname
        if lib.is_file():
            return lib
        compile_lib(tmp)
        try:
            os.replace(tmp, final)
        except OSError:  # another process won the race: use its (identical) library
            if not lib.is_file():
                raise
        return lib
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _build(ctrl: TightenedSMPC, options: CodegenOptions) -> Path:
    """Export, compile (or reuse from the cache) and return the shared library's path."""
    sysd = ctrl.system
    # the filter is part of every bundle; solve_state does not use it (the loop gives the state)
    kf = steady_state_kalman(sysd.A, sysd.C, np.eye(sysd.n_states), np.eye(sysd.n_outputs))

    def generate(tmp: Path) -> str:
        generate_bundle(ctrl, kf, tmp, options, metadata={"purpose": "monte carlo (experiments.compiled_qp)"})
        return str(json.loads((tmp / "bundle.json").read_text())["problem_data_sha256"])

    sources = sorted(LIB_SOURCES) + sorted(f for f in TEMPLATE_FILES if f.endswith(".h"))
    return cached_library(generate, sources, compile_shared, "libsmpc_ctrl.so", options.__dict__)


def _shift_warm(warm: NDArray[np.int32], shift: NDArray[np.int32]) -> None:
    """Move every warm start one prediction step earlier, in place (see :func:`rt.codegen.shift_map`)."""
    rows = warm[:, 1:]
    ok = (rows >= 0) & (rows < shift.size)
    rows[ok] = shift[rows[ok]]


class CompiledTightenedSMPC:
    """:class:`TightenedSMPC` answered by the compiled C ladder (module docstring).

    Parameters
    ----------
    base : TightenedSMPC
        The controller whose QP is exported (kept for its plan data and the model).
    options : CodegenOptions, optional
        Solver caps and tolerances; the output clamp ``tau_max`` defaults to the largest bound of
        the untightened input box, so the clamp never acts inside the constraints.
    warm_start : bool
        Start each sample's QPs from the previous sample's active set (``smpc_solve_state_warm``;
        same answers to round-off, far fewer iterations along a trajectory). ``reset()`` (the
        start of a run) forgets it.
    """

    #: the batch call runs in C through ctypes, which releases the GIL: the batch runner can spread
    #: groups over threads of one process (each controller loads its own copy of the library)
    releases_gil = True

    def __init__(self, base: TightenedSMPC, options: CodegenOptions | None = None, *, warm_start: bool = True) -> None:
        if not isinstance(base, TightenedSMPC):
            raise ValidationError("base", f"expected a TightenedSMPC, got {type(base).__name__}")
        if options is None:
            bound = float(np.max(np.abs(np.concatenate([base.u_lo, base.u_hi]))))
            options = CodegenOptions(tau_max=bound)
        self.base = base
        self.system = base.system
        self.Ts = base.Ts
        self.n_inputs = base.n_inputs
        self.options = options
        self.library = _build(base, options)
        self._c = CController(self.library)
        self.warm_start = bool(warm_start)
        self._shift = shift_map(base)
        self._warm = self._c.new_warm(1)
        self._batch_warm: NDArray[np.int32] | None = None

    def reset(self) -> None:
        """Forget the warm start (the law itself is static)."""
        self._warm[:] = 0

    def step(self, x: ArrayLike, ref: ArrayLike | None = None) -> StepResult:
        """One sample at the state ``x`` (module docstring for the statuses)."""
        if ref is not None and np.any(np.asarray(ref, dtype=float) != 0):
            raise ValidationError("ref", "the compiled QP regulates to the origin; shift the model coordinates")
        xv = np.asarray(x, dtype=float).reshape(1, -1)
        t0 = time.perf_counter()
        if self.warm_start:
            _shift_warm(self._warm, self._shift)
        U, code, qps, its = self._c.solve_state_batch(xv, self._warm if self.warm_start else None)
        dt = time.perf_counter() - t0
        c = int(code[0])
        status = int(self._status(c, qps[0]))
        return StepResult(np.array(U[0]), list(SolverStatus)[status], dt, c, None,
                          {"iterations": int(its[0]), "fallback": c >= 7})

    @staticmethod
    def _status(code: Any, qp_status: Any) -> Any:
        """Status index per exit code (vectorised)."""
        code, qps = np.asarray(code), np.asarray(qp_status)
        return np.where(code <= 4, _OPT, np.where(code == 8, _ERR, np.where(qps == _QP_MAXIT, _MAXIT, _INF)))

    def batch_policy(self) -> "CompiledTightenedSMPC":
        """This controller is its own batch policy (:meth:`solve_batch`)."""
        return self

    def begin_batch(self, rows: int) -> None:
        """A new batch of ``rows`` runs starts: cold warm starts, one per run."""
        self._batch_warm = self._c.new_warm(rows)

    def solve_batch(self, X: NDArray[np.float64]) -> BatchAnswer:
        """All states of a batch in one C call (``smpc_solve_state_batch[_warm]``)."""
        warm = None
        if self.warm_start:
            if self._batch_warm is None or self._batch_warm.shape[0] != X.shape[0]:
                self.begin_batch(X.shape[0])
            warm = self._batch_warm
            _shift_warm(warm, self._shift)
        U, code, qps, _ = self._c.solve_state_batch(X, warm)
        return BatchAnswer(U, code.astype(np.int64), self._status(code, qps).astype(np.int64))
