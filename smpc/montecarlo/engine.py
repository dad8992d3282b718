"""Running a study: resolution, the four runners, streaming to the store, assembly of results and summary.

Runners (``runner=``)
---------------------
``serial``
    The plain per-run loop (:func:`smpc.montecarlo.loop.simulate_run`) in this process: the reference.
``jax``
    :mod:`smpc.montecarlo.jax_runner`, for fixed-computation controllers (a saturated linear law,
    e.g. LQR, with a steady-state Kalman filter or the true state) on a linear plant. Runs are
    simulated in batches of ``chunk_size`` runs (default: :func:`_jax_chunk`, 256 to 2048, fixed when
    the study is created; run ``i`` is always in batch ``i // chunk_size``, padded, so that resumed or
    extended studies are bit-identical), pipelined (a batch computes while the next one's inputs
    are drawn), and each batch's runs are stored as it ends.
``batch``
    :mod:`smpc.montecarlo.batch`, for memoryless controllers that answer many states in one call
    (``controller.batch_policy()``, e.g. the compiled offline-tightened QP SMPC) on a linear plant:
    runs in groups of ``chunk_size`` (run ``i`` is in group ``i // chunk_size``, padded, as for ``jax``;
    default: :func:`_batch_chunk`, at most 256, fixed when the study is created), one policy call per
    time step of a group; with ``workers > 1`` the groups are spread over a process pool (one compiled
    controller per worker). A study's group sizes are recorded in study.json (``chunk_sizes``) and
    reused when it is resumed or extended, whatever ``workers`` is then.
``process``
    A :class:`concurrent.futures.ProcessPoolExecutor` with the ``spawn`` context and ``workers``
    processes; each worker builds (compiles) every controller of the study once, in its
    initializer, and runs chunks of run indices; the parent stores each chunk's runs as it returns.
    Without ``chunk_size`` the chunks follow the runs' cost (:class:`_AdaptiveRuns`: one run first,
    then about :data:`TASK_TARGET_S` seconds of runs per chunk), so a kill loses little work; the
    ``dask`` runner sizes its tasks the same way.
``dask``
    The same tasks on a Dask distributed cluster (``scheduler`` = its address, e.g.
    ``tcp://10.0.0.5:8786``, or a ``distributed.Client``); needs the optional ``dask`` and
    ``distributed`` packages on the client and on every worker, and the project importable on the
    workers (same version). Each worker process builds a controller once (a per-process cache keyed
    by the study's fingerprint); results come back to this process and go to the same store.
``auto`` (default)
    ``jax`` for batchable controllers, ``batch`` for controllers with a batch policy, otherwise ``dask`` when a scheduler is given, ``process`` when
    ``workers > 1``, else ``serial``.

Whatever the runner, run ``i`` uses the random inputs drawn from child ``i`` of
``SeedSequence(seed)``; ``serial``, ``process`` and ``dask`` execute the same numpy code and give
bit-identical results files, ``jax`` agrees with them to rounding (about 1e-15 relative).

Resumption: runs already in the store are skipped; the results file is assembled from the
stored runs in index order, so an interrupted and resumed study (same runner) writes the same
bytes as an uninterrupted one.
"""

from __future__ import annotations

import math
import os
import platform
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

import numpy as np
from tqdm.auto import tqdm

from smpc.errors import ValidationError
from smpc.montecarlo.assembly import assemble
from smpc.montecarlo.batch import batch_policy_of
from smpc.montecarlo.builtins import linear_feedback_of
from smpc.montecarlo.config import Study
from smpc.montecarlo.loop import ClosedLoop, build_closed_loop, build_plant
from smpc.montecarlo.noise import check_noise_size
from smpc.montecarlo.registry import PlantModel, resolve_controller, resolve_plant
from smpc.montecarlo.runners import _batch, _dask, _jax, _process, _serial
from smpc.montecarlo.store import StudyStore, write_json

# names tests and benchmarks reach through this module, which held the runners, tasks and assembly until it was split
from smpc.montecarlo.runners import TASK_MAX_RUNS, TASK_TARGET_S, _AdaptiveRuns, _jax_batches  # noqa: F401
from smpc.montecarlo.tasks import _batch_group, _padded_inputs  # noqa: F401

__all__ = ["RUNNERS", "ResolvedStudy", "StudyOutcome", "resolve_study", "run_study", "assemble", "default_versions"]

RUNNERS = ("auto", "serial", "jax", "batch", "process", "dask")
JAX_CHUNK = 256  #: smallest default runs per JAX batch (see :func:`_jax_chunk`)
JAX_CHUNK_MAX = 2048  #: largest default runs per JAX batch
BATCH_CHUNK = 256  #: largest default group of the ``batch`` runner (see :func:`_batch_chunk`)
#: group sizes of studies whose study.json predates the recorded ``chunk_sizes``
_LEGACY_CHUNKS = {"jax": 256, "batch": 64}


def _jax_chunk(runs: int) -> int:
    """Default JAX batch size of a new study: XLA's time per step falls with the batch (on 2 cores,
    arm LQR + Kalman: 3.8e6 steps/s at 256 runs, 6.8e6 at 2048), and four batches or more let the
    engine draw one batch's inputs while the previous one runs. 256 up to 1024 runs, then
    ``runs / 4`` up to 2048. Fixed when the study is created (study.json ``chunk_sizes``)."""
    return int(min(JAX_CHUNK_MAX, max(JAX_CHUNK, math.ceil(runs / 4))))


def _batch_chunk(runs: int, workers: int) -> int:
    """Default group size of the batch runner for a new study: large groups amortise the per-step
    Python work over more runs (64 -> 256 runs: about 1.5x the steps per second of a worker), but
    every worker should get two groups or more. Fixed when the study is created (study.json
    ``chunk_sizes``), so that resuming with other workers keeps the grouping."""
    return int(min(BATCH_CHUNK, max(32, math.ceil(runs / (2 * max(1, workers))))))


def default_versions() -> dict[str, str]:
    """Interpreter and numerical-stack versions (callers may pass their own, e.g. ``experiments.versions``)."""
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for name in ("smpc-arm", "numpy", "scipy", "jax", "tqdm", "dask", "distributed"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


@dataclass(frozen=True)
class ResolvedStudy:
    """A study with its factories resolved to import paths (what travels to workers).

    Attributes
    ----------
    study : Study
    plant_target : str
    controller_targets : tuple of (name, target)
    """

    study: Study
    plant_target: str
    controller_targets: tuple[tuple[str, str], ...]

    def target(self, name: str) -> str:
        return dict(self.controller_targets)[name]


@dataclass(frozen=True)
class StudyOutcome:
    """What :func:`run_study` did.

    Attributes
    ----------
    out_dir : Path
    results_path, summary_path, timings_path : Path
    summary : dict
        The content of ``summary.json``.
    computed : dict
        Controller -> runs computed by this call (the others were resumed from the store).
    runners : dict
        Controller -> runner used.
    """

    out_dir: Path
    results_path: Path
    summary_path: Path
    timings_path: Path
    summary: dict[str, Any]
    computed: dict[str, int]
    runners: dict[str, str]


def resolve_study(study: Study) -> ResolvedStudy:
    """Resolve the plant and controller kinds to import paths (raises naming the field)."""
    plant_t = resolve_plant(study.plant.kind)
    ctrls = tuple((c.name, resolve_controller(c.kind, f"controllers[{i}].kind")) for i, c in enumerate(study.controllers))
    return ResolvedStudy(study, plant_t, ctrls)


def _validate(study: Study, model: PlantModel) -> tuple[int, int, int, int]:
    """Check the study's sizes against the plant; returns (n plant states, m, p, q)."""
    sysd = model.system
    n = len(model.plant.state()) if model.plant is not None else sysd.n_states
    m, p, q = sysd.n_inputs, sysd.n_outputs, sysd.n_disturbances
    init = study.initial_state
    size = len(init.mean) if init.mean is not None else len(init.low)  # type: ignore[arg-type]
    if size not in (n, sysd.n_states):
        key = "mean" if init.mean is not None else "low"
        raise ValidationError(f"initial_state.{key}", f"expected {n} values (the plant's states), got {size}")
    check_noise_size("process_noise", study.process_noise, q, study.steps, study.base_dir)
    check_noise_size("measurement_noise", study.measurement_noise, p, study.steps, study.base_dir)
    if study.reference is not None and len(study.reference) != sysd.n_states:
        raise ValidationError("reference", f"expected {sysd.n_states} values (a target state), got {len(study.reference)}")
    sizes = {"state": n, "input": m, "output": p}
    for i, c in enumerate(study.constraints):
        if not c.index < sizes[c.signal]:
            raise ValidationError(f"constraints[{i}].index", f"{c.signal} has {sizes[c.signal]} components, got index {c.index}")
    ms = study.metrics
    if ms.cost_Q is not None and len(ms.cost_Q) != n:
        raise ValidationError("metrics.cost_Q", f"expected {n} values, got {len(ms.cost_Q)}")
    if ms.cost_R is not None and len(ms.cost_R) != m:
        raise ValidationError("metrics.cost_R", f"expected {m} values, got {len(ms.cost_R)}")
    if not ms.settling_index < n:
        raise ValidationError("metrics.settling_index", f"expected 0..{n - 1}, got {ms.settling_index}")
    return n, m, p, q


def _batchable(loop: ClosedLoop) -> bool:
    return (loop.model.plant is None and linear_feedback_of(loop.controller) is not None
            and (loop.feedback == "true_state" or (loop.feedback == "estimate" and loop.estimator is not None)))


def _policy_batchable(loop: ClosedLoop) -> bool:
    return (loop.model.plant is None and batch_policy_of(loop.controller) is not None
            and (loop.reference is None or not np.any(loop.reference))
            and (loop.feedback in ("true_state", "measurement")
                 or (loop.feedback == "estimate" and loop.estimator is not None)))


# --------------------------------------------------------------------------- the study
def _check_run_options(runner: str, mp_context: str, workers: int | None, chunk_size: int | None,
                       scheduler: Any) -> None:
    """The options of :func:`run_study` that do not depend on the study (errors name the field)."""
    if runner not in RUNNERS:
        raise ValidationError("runner", f"expected one of {', '.join(RUNNERS)}, got {runner!r}")
    if mp_context not in ("spawn", "forkserver"):
        raise ValidationError("mp_context", f"expected 'spawn' or 'forkserver', got {mp_context!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValidationError("workers", f"expected an integer >= 1, got {workers!r}")
    if chunk_size is not None and (isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1):
        raise ValidationError("chunk_size", f"expected an integer >= 1, got {chunk_size!r}")
    if runner == "dask" and scheduler is None:
        raise ValidationError("scheduler", "the dask runner needs a scheduler address (--scheduler)")


def _choose_runners(loops: dict[str, ClosedLoop], runner: str, workers: int | None,
                    scheduler: Any) -> dict[str, str]:
    """Controller -> runner: the one asked for (checked against what the controller allows), or under
    ``auto`` JAX, then batch, then Dask / process pool / serial (module docstring)."""
    chosen: dict[str, str] = {}
    for name, loop in loops.items():
        if runner == "jax" and not _batchable(loop):
            raise ValidationError("runner", f"controller {name!r} is not a fixed linear law on a linear plant "
                                            "with a steady-state filter or the true state: it cannot run batched in JAX")
        if runner == "batch" and not _policy_batchable(loop):
            raise ValidationError("runner", f"controller {name!r} has no batch policy on a linear plant "
                                            "(controller.batch_policy(), zero reference): it cannot use the batch runner")
        if runner in ("jax", "auto") and _batchable(loop):
            chosen[name] = "jax"
        elif runner in ("batch", "auto") and _policy_batchable(loop):
            chosen[name] = "batch"
        elif runner == "auto":
            chosen[name] = "dask" if scheduler is not None else ("process" if (workers or 1) > 1 else "serial")
        else:
            chosen[name] = runner
    return chosen


def _chunk_sizes(store: StudyStore, study: Study, workers: int | None, chunk_size: int | None) -> dict[str, int]:
    """Group sizes of the JAX and batch runners: ``chunk_size`` when given, else those the study was created
    with (a resumed or extended study keeps its grouping, hence its results bit for bit), else the defaults
    for a new study."""
    old = store.previous_meta()
    if old is None:
        chunks = {"jax": _jax_chunk(study.runs), "batch": _batch_chunk(study.runs, workers or 1)}
    else:
        chunks = dict(old.get("chunk_sizes", _LEGACY_CHUNKS))
    if chunk_size is not None:
        chunks = {"jax": chunk_size, "batch": chunk_size}
    return chunks


def _dispatch(resolved: ResolvedStudy, loops: dict[str, ClosedLoop], todo: dict[str, list[int]],
              chosen: dict[str, str], chunks: dict[str, int], store: StudyStore, bar: Any, workers: int | None,
              scheduler: Any, chunk_size: int | None, mp_context: str) -> None:
    """Run the unfinished runs ``todo`` of each controller with its runner: serial and JAX in turn, then
    the batch, process-pool and Dask runners, each over all the controllers it holds."""
    pool_todo: dict[str, list[int]] = {}
    dask_todo: dict[str, list[int]] = {}
    batch_todo: dict[str, list[int]] = {}
    for name, loop in loops.items():
        if not todo[name]:
            continue
        r = chosen[name]
        if r == "serial":
            _serial(resolved, loop, todo[name], store, bar)
        elif r == "jax":
            _jax(resolved, loop, todo[name], store, bar, int(chunks["jax"]))
        elif r == "batch":
            batch_todo[name] = todo[name]
        elif r == "process":
            pool_todo[name] = todo[name]
        else:
            dask_todo[name] = todo[name]
    if batch_todo:
        _batch(resolved, loops, batch_todo, store, bar, workers or 1, int(chunks["batch"]), mp_context)
    if pool_todo:
        _process(resolved, loops, pool_todo, store, bar, workers or (os.cpu_count() or 1), chunk_size, mp_context)
    if dask_todo:
        _dask(resolved, loops, dask_todo, store, bar, scheduler, chunk_size)


def run_study(study: Study, out: str | Path, *, runner: str = "auto", workers: int | None = None,
              scheduler: Any = None, chunk_size: int | None = None, progress: bool = True,
              versions: dict[str, str] | Callable[[], dict[str, str]] | None = None, confidence: float = 0.95,
              mp_context: str = "spawn") -> StudyOutcome:
    """Run (or resume) a study into the directory ``out`` and write its results and summary.

    Parameters
    ----------
    study : Study
    out : path
        The study's directory (:class:`smpc.montecarlo.store.StudyStore`); finished runs found
        there are not recomputed.
    runner : {"auto", "serial", "jax", "batch", "process", "dask"}
        See the module docstring.
    workers : int, optional
        Processes of the ``process`` runner (default: ``os.cpu_count()`` when asked for, else 1).
    scheduler : str or distributed.Client, optional
        Dask scheduler address (implies ``runner="dask"`` under ``auto``).
    chunk_size : int, optional
        Runs per task (pool, Dask) or per batch (JAX, default 256; batch runner, default 64).
    progress : bool
        tqdm progress bar with ETA (runs).
    versions : dict or callable, optional
        Versions recorded in the results (default :func:`default_versions`).
    confidence : float
        Level of the Clopper-Pearson intervals.
    mp_context : {"spawn", "forkserver"}
        Start method of the process pool.

    Returns
    -------
    StudyOutcome

    Raises
    ------
    ValidationError
        A wrong study field, an unavailable runner (field ``runner``), a directory that holds
        another study (field ``out``).
    """
    _check_run_options(runner, mp_context, workers, chunk_size, scheduler)
    resolved = resolve_study(study)
    model = build_plant(study, resolved.plant_target)
    n, m, p, q = _validate(study, model)
    loops = {name: build_closed_loop(study, name, model, t) for name, t in resolved.controller_targets}
    vers = versions() if callable(versions) else (versions or default_versions())

    chosen = _choose_runners(loops, runner, workers, scheduler)

    store = StudyStore(out)
    backends = {name: ("jax" if r == "jax" else "numpy") for name, r in chosen.items()}
    chunks = _chunk_sizes(store, study, workers, chunk_size)
    meta = {"identity": study.identity(), "fingerprint": study.fingerprint(), "study": study.to_dict(),
            "runs": study.runs, "seed": study.seed, "plant_target": resolved.plant_target,
            "controller_targets": dict(resolved.controller_targets), "runners": chosen, "versions": vers,
            "chunk_sizes": chunks}
    store.open(meta)
    todo = {name: sorted(set(range(study.runs)) - store.finished(name)) for name in loops}
    total = sum(len(v) for v in todo.values())
    bar = tqdm(total=total, desc=f"mc {study.name}", unit="run", disable=not progress, dynamic_ncols=True)
    try:
        _dispatch(resolved, loops, todo, chosen, chunks, store, bar, workers, scheduler, chunk_size, mp_context)
    finally:
        bar.close()
    summary = assemble(resolved, store, loops, model, versions=vers, backends=backends, confidence=confidence)
    summary["runners"] = chosen
    write_json(store.summary_path, summary)
    return StudyOutcome(store.root, store.results_path, store.summary_path, store.timings_path, summary,
                        {k: len(v) for k, v in todo.items()}, chosen)
