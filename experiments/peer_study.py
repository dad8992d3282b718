"""``smpc study peer``: our SMPCs beside ampyc's on ampyc's own linear example, same noise for all.

Plant: :mod:`plants.ampyc_linear` (the segway of ampyc's ``sim_SMPC`` notebook, ``x+ = A x + B u + w``).
Controllers: :mod:`experiments.peer_controllers`. Noise laws, all with mean 0 and ``Cov(w) = W``
(``w = L e``, ``L L' = W``, the components of ``e`` independent with mean 0 and variance 1):

``gaussian``
    ``e ~ N(0, 1)``: the law ampyc's PRS is designed for.
``uniform``
    ``e ~ U(-sqrt(3), sqrt(3))``.
``two_point``
    ``e = sqrt((1 - q)/q)`` with probability ``q``, ``-sqrt(q/(1 - q))`` otherwise: the law that
    attains Cantelli's bound ``P(e >= t) <= 1/(1 + t^2)`` at ``t = sqrt((1 - q)/q)``; with
    ``q = p = 0.1`` its kick ``3 sigma`` equals the Cantelli back-off of a one-step prediction and
    exceeds the Gaussian (chi-squared) one, ``sqrt(chi2_2^{-1}(0.9)) sigma = 2.146 sigma``.

Run ``r`` of law ``l`` draws its noise from ``SeedSequence(seed, spawn_key=(l, r))``; every
controller of that run sees the same ``w(0..T-1)`` from the same ``x0``. Each finished run is
one ``.npz`` under ``OUT/runs/<law>/`` (written atomically): an interrupted study resumes where it
stopped. The summary (:mod:`experiments.peer_report`) is computed from the stored runs only.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from numpy.typing import NDArray

from experiments.peer_controllers import AMPYC, OURS, PeerController, build_controllers
from plants.ampyc_linear import NOTEBOOK, SegwayParameters, segway_system
from smpc.errors import ValidationError
from smpc.validation import positive_int, real_scalar

__all__ = ["LAWS", "SCENARIOS", "PeerConfig", "standard_noise", "run_noise", "simulate_run", "run_study", "load_runs"]

LAWS = ("gaussian", "uniform", "two_point")

#: named plants: the notebook's problem, and a variant whose velocity bound (20 deg/s instead of 45) binds one
#: step ahead from x0 = (-27 deg, 14 deg/s) (without noise the QP's mean sits on the one-step back-off at
#: x(2..4)): there a back-off meets a single disturbance and the law's tail decides (15 steps: it binds early)
SCENARIOS = {
    "notebook": NOTEBOOK,
    "velocity_bound": dataclasses.replace(NOTEBOOK, velocity_bound_deg=20.0, x0_deg=(-27.0, 14.0), steps=15),
}


@dataclass(frozen=True)
class PeerConfig:
    """Configuration of the peer study (recorded in its JSON).

    Parameters
    ----------
    runs : int
        Monte Carlo runs per noise law (500).
    probability : float
        Admitted violation probability per constraint and step (0.1: ampyc's notebook level ``p = 0.9``).
    two_point_q : float
        ``q`` of the two-point law (0.1 = ``probability``: Cantelli's extremal law).
    laws, controllers : tuple of str
        Subsets of :data:`LAWS` and of the kinds of :mod:`experiments.peer_controllers`.
    seed : int
        Root seed.
    confidence : float
        Level of the Clopper-Pearson intervals (0.95).
    plant : SegwayParameters
        The notebook's parameters (horizon 10, 40 steps, x0 = (20 deg, 30 deg/s)).
    ct_w : (float, float) or None
        ampyc_ct's disturbance box (``None``: ampyc's own).
    tolerance : float
        Relative slack of a bound not counted as a violation (1e-4: QP solver accuracy; the noise is
        ``sigma = 1.28 deg`` against bounds of 30 deg).
    """

    runs: int = 500
    probability: float = 0.1
    two_point_q: float = 0.1
    laws: tuple[str, ...] = LAWS
    controllers: tuple[str, ...] = OURS + AMPYC
    seed: int = 0
    confidence: float = 0.95
    plant: SegwayParameters = NOTEBOOK
    ct_w: tuple[float, float] | None = None
    tolerance: float = 1e-4

    def __post_init__(self) -> None:
        positive_int("runs", self.runs)
        real_scalar("probability", self.probability, positive=True, high=1.0, high_inclusive=False)
        real_scalar("two_point_q", self.two_point_q, positive=True, high=1.0, high_inclusive=False)
        real_scalar("confidence", self.confidence, positive=True, high=1.0, high_inclusive=False)
        if not self.laws or any(law not in LAWS for law in self.laws):
            raise ValidationError("laws", f"expected some of {LAWS}, got {self.laws!r}")
        if not self.controllers or any(c not in OURS + AMPYC for c in self.controllers):
            raise ValidationError("controllers", f"expected some of {OURS + AMPYC}, got {self.controllers!r}")
        real_scalar("tolerance", self.tolerance, nonnegative=True)
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValidationError("seed", f"expected an integer >= 0, got {self.seed!r}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (tuples as lists)."""
        d = asdict(self)
        d["plant"] = asdict(self.plant)
        return d


def standard_noise(law: str, shape: tuple[int, ...], rng: np.random.Generator, q: float = 0.1) -> NDArray[np.float64]:
    """Independent standardised draws (mean 0, variance 1) of ``law`` (module docstring)."""
    if law == "gaussian":
        return rng.standard_normal(shape)
    if law == "uniform":
        return rng.uniform(-math.sqrt(3.0), math.sqrt(3.0), shape)
    if law == "two_point":
        hi, lo = math.sqrt((1.0 - q) / q), -math.sqrt(q / (1.0 - q))
        return np.where(rng.random(shape) < q, hi, lo)
    raise ValidationError("law", f"expected one of {LAWS}, got {law!r}")


def run_noise(config: PeerConfig, law: str, run: int) -> NDArray[np.float64]:
    """``w(0..T-1)`` (T, 2) of run ``run`` of ``law`` [rad, rad/s]: ``L e`` with ``L L' = W``."""
    seq = np.random.SeedSequence(config.seed, spawn_key=(LAWS.index(law), run))
    e = standard_noise(law, (config.plant.steps, 2), np.random.default_rng(seq), config.two_point_q)
    L = np.linalg.cholesky(config.plant.W) if config.plant.noise_variance > 0 else np.zeros((2, 2))
    return e @ L.T


def simulate_run(controllers: dict[str, PeerController], plant: SegwayParameters,
                 w: NDArray[np.float64]) -> dict[str, NDArray]:
    """Every controller's closed loop from ``plant.x0`` under the same noise ``w`` (T, 2).

    Returns ``{"w": w, "<name>_x": (T+1, 2), "<name>_u": (T, 1), "<name>_t": (T,) [s],
    "<name>_relaxed": (T,) bool, "<name>_fallback": (T,) bool}``.
    """
    sysd = segway_system(plant)
    A, B = sysd.A, sysd.B
    T = w.shape[0]
    out: dict[str, NDArray] = {"w": np.asarray(w, dtype=float)}
    for name, ctrl in controllers.items():
        x = np.empty((T + 1, 2))
        u = np.empty((T, 1))
        t = np.empty(T)
        rel = np.zeros(T, dtype=bool)
        fb = np.zeros(T, dtype=bool)
        x[0] = plant.x0
        ctrl.reset(x[0])
        for k in range(T):
            s = ctrl.step(x[k].copy(), k)
            u[k], t[k], rel[k], fb[k] = s.u, s.time_s, s.relaxed, s.fallback
            x[k + 1] = A @ x[k] + B @ u[k] + w[k]
        out.update({f"{name}_x": x, f"{name}_u": u, f"{name}_t": t, f"{name}_relaxed": rel, f"{name}_fallback": fb})
    return out


def _run_path(out: Path, law: str, run: int) -> Path:
    return out / "runs" / law / f"run_{run:05d}.npz"


def _write_atomic(path: Path, arrays: dict[str, NDArray]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _is_complete(path: Path, config: PeerConfig) -> bool:
    """A stored run counts when it holds every controller of ``config`` and the noise it must have."""
    if not path.exists():
        return False
    try:
        with np.load(path) as z:
            return all(f"{c}_x" in z.files for c in config.controllers) and "w" in z.files
    except (OSError, ValueError, EOFError):
        return False


_WORKER: dict[str, Any] = {}


def _init_worker(config: PeerConfig) -> None:
    _WORKER["config"] = config
    _WORKER["controllers"] = build_controllers(config.controllers, config.plant, config.probability,
                                               config.plant.steps, ct_w=config.ct_w)


def _do_task(task: tuple[str, int, str]) -> tuple[str, int]:
    law, run, out = task
    config: PeerConfig = _WORKER["config"]
    w = run_noise(config, law, run)
    arrays = simulate_run(_WORKER["controllers"], config.plant, w)
    _write_atomic(_run_path(Path(out), law, run), arrays)
    return law, run


def _pending(config: PeerConfig, out: Path) -> list[tuple[str, int, str]]:
    return [(law, r, str(out)) for law in config.laws for r in range(config.runs)
            if not _is_complete(_run_path(out, law, r), config)]


def run_study(config: PeerConfig, out: Path, *, workers: int = 1, progress: bool = True) -> int:
    """Simulate every missing run (resumable); returns the number of runs simulated now.

    ``workers > 1`` uses a process pool (each process builds the controllers once); the results do
    not depend on it (each run's noise comes from its own seed).
    """
    from tqdm import tqdm

    workers = positive_int("workers", workers)
    tasks = _pending(config, out)
    bar = tqdm(total=len(tasks), desc="peer runs", unit="run", disable=not progress or not tasks)
    try:
        if workers == 1 or len(tasks) <= 1:
            _init_worker(config) if tasks else None
            for task in tasks:
                _do_task(task)
                bar.update(1)
        else:
            with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(config,)) as pool:
                for _ in pool.map(_do_task, tasks, chunksize=4):
                    bar.update(1)
    finally:
        bar.close()
    return len(tasks)


def load_runs(config: PeerConfig, out: Path, law: str, *, partial: bool = False) -> Iterator[dict[str, NDArray]]:
    """The stored runs of ``law`` in run order.

    ``partial=False``: every run of ``config.runs`` must be there; ``True``: the complete ones only
    (an interrupted study summarised as far as it got; the count is reported, not hidden).
    """
    for r in range(config.runs):
        path = _run_path(out, law, r)
        if not _is_complete(path, config):
            if partial:
                continue
            raise ValidationError("runs", f"run {r} of law {law!r} is missing in {path.parent}; run the study first")
        with np.load(path) as z:
            yield {k: z[k] for k in z.files}
