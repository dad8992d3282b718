"""Random inputs of one run: the initial state and the process/measurement noise sequences.

Everything random in a run is drawn here, in a fixed order, from one generator
seeded by the run's :class:`numpy.random.SeedSequence` (child ``i`` of
``SeedSequence(study.seed).spawn(runs)``)::

    rng = default_rng(child_i)
    x0  = initial-state draw          (n,)
    w   = process-noise draw          (K, q)   w_k held over sample k, enters as F w_k
    v   = measurement-noise draw      (K, p)   added to y_k = C x_k

Every runner (plain loop, JAX, process pool, Dask) consumes exactly these
arrays, so a run is the same realisation whatever executes it, and child ``i``
does not depend on the number of runs (extending a study keeps its first runs).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.stats
from numpy.typing import NDArray

from smpc.errors import ValidationError
from smpc.montecarlo.config import InitialStateSpec, NoiseSpec, Study

__all__ = ["RunInputs", "run_seeds", "draw_noise", "draw_initial_state", "draw_run_inputs", "check_noise_size"]


@dataclass(frozen=True, eq=False)
class RunInputs:
    """The random inputs of one run.

    Attributes
    ----------
    index : int
        Run index ``i``.
    x0 : (n,) array
        Initial plant state.
    w : (K, q) array
        Process noise per step.
    v : (K, p) array
        Measurement noise per step.
    """

    index: int
    x0: NDArray[np.float64]
    w: NDArray[np.float64]
    v: NDArray[np.float64]


def run_seeds(seed: int, runs: int) -> list[np.random.SeedSequence]:
    """``SeedSequence(seed).spawn(runs)``: one independent child per run (child ``i`` has spawn key ``(i,)``)."""
    return np.random.SeedSequence(seed).spawn(runs)


@functools.lru_cache(maxsize=8)
def _load_replay(path: str, key: str | None) -> NDArray[np.float64]:
    p = Path(path)
    try:
        if p.suffix == ".npz":
            with np.load(p) as z:
                names = list(z.keys())
                k = key if key is not None else (names[0] if len(names) == 1 else None)
                if k is None or k not in names:
                    raise ValidationError("file", f"{p}: give key (arrays: {', '.join(names)})")
                arr = np.array(z[k], dtype=float)
        elif p.suffix == ".npy":
            arr = np.array(np.load(p), dtype=float)
        else:
            arr = np.loadtxt(p, delimiter=",", ndmin=2, dtype=float)
    except FileNotFoundError as exc:
        raise ValidationError("file", f"replay file not found: {p}") from exc
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or not np.all(np.isfinite(arr)):
        raise ValidationError("file", f"{p}: expected finite values of shape (K, q) or (R, K, q), got {arr.shape}")
    arr.setflags(write=False)
    return arr


def _replay_path(spec: NoiseSpec, base_dir: str) -> str:
    assert spec.file is not None
    p = Path(spec.file)
    return str(p if p.is_absolute() else Path(base_dir) / p)


def check_noise_size(field: str, spec: NoiseSpec, size: int, steps: int, base_dir: str) -> None:
    """Check that ``spec`` produces ``size`` components over ``steps`` steps (raises naming ``field``)."""
    if spec.kind == "none":
        return
    if spec.kind == "replay":
        try:
            arr = _load_replay(_replay_path(spec, base_dir), spec.key)
        except ValidationError as exc:
            raise ValidationError(f"{field}.file", str(exc).split(": ", 1)[1]) from exc
        if arr.shape[2] != size or arr.shape[1] < steps:
            raise ValidationError(f"{field}.file", f"expected (K >= {steps}, {size}) per run, got {arr.shape[1:]}")
        return
    n = spec.size()
    if n != size:
        name = "cov" if spec.cov is not None else ("std" if spec.std is not None else "bound")
        raise ValidationError(f"{field}.{name}", f"expected {size} components (the plant has {size}), got {n}")


def draw_noise(spec: NoiseSpec, size: int, steps: int, rng: np.random.Generator, *, run_index: int = 0,
               base_dir: str = ".") -> NDArray[np.float64]:
    """Draw a ``(steps, size)`` noise sequence from ``spec`` with ``rng``.

    Parameters
    ----------
    spec : NoiseSpec
    size : int
        Components per step (q or p).
    steps : int
        K.
    rng : numpy.random.Generator
    run_index : int
        Selects the replayed sequence ``run_index mod R_file``.
    base_dir : str
        Folder of relative replay files.

    Returns
    -------
    (steps, size) array
    """
    if spec.kind == "none" or size == 0:
        return np.zeros((steps, size))
    if spec.kind == "gaussian":
        if spec.cov is not None:
            cov = np.array(spec.cov)
            # eigen-factor (works for singular PSD covariances)
            lam, V = np.linalg.eigh(0.5 * (cov + cov.T))
            Lf = V * np.sqrt(np.clip(lam, 0.0, None))
            return rng.standard_normal((steps, size)) @ Lf.T
        return rng.standard_normal((steps, size)) * np.array(spec.std)
    if spec.kind == "uniform":
        b = np.array(spec.bound)
        return rng.uniform(-1.0, 1.0, (steps, size)) * b
    if spec.kind == "truncated_gaussian":
        std = np.array(spec.std)
        b = np.array(spec.bound)
        out = np.zeros((steps, size))
        for j in range(size):
            if std[j] > 0:
                a = b[j] / std[j]
                out[:, j] = std[j] * scipy.stats.truncnorm.rvs(-a, a, size=steps, random_state=rng)
        return out
    if spec.kind == "replay":
        arr = _load_replay(_replay_path(spec, base_dir), spec.key)
        return np.array(arr[run_index % arr.shape[0], :steps, :size])
    raise ValidationError("kind", f"unknown noise kind {spec.kind!r}")  # pragma: no cover - validated earlier


def draw_initial_state(spec: InitialStateSpec, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
    """Draw ``x(0)`` (n,) from the initial-state distribution."""
    if spec.kind == "uniform":
        return rng.uniform(np.array(spec.low), np.array(spec.high))
    mean = np.array(spec.mean, dtype=float)
    if spec.kind == "fixed":
        return mean.copy()
    if spec.cov is not None:
        cov = np.array(spec.cov)
        lam, V = np.linalg.eigh(0.5 * (cov + cov.T))
        return mean + (V * np.sqrt(np.clip(lam, 0.0, None))) @ rng.standard_normal(n)
    return mean + np.array(spec.std) * rng.standard_normal(n)


def draw_run_inputs(study: Study, index: int, seed: np.random.SeedSequence, n: int, q: int, p: int) -> RunInputs:
    """All random inputs of run ``index`` from its seed, in the documented order (x0, w, v)."""
    rng = np.random.default_rng(seed)
    x0 = draw_initial_state(study.initial_state, n, rng)
    w = draw_noise(study.process_noise, q, study.steps, rng, run_index=index, base_dir=study.base_dir)
    v = draw_noise(study.measurement_noise, p, study.steps, rng, run_index=index, base_dir=study.base_dir)
    return RunInputs(index, x0, w, v)
