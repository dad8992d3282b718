"""Running a study: resolution, the choice of runners (:data:`smpc.montecarlo.runners.RUNNER_TABLE`),
streaming to the store, assembly of results and summary.

Runners (``runner=``)
---------------------
``serial``
    The plain per-run loop (:func:`smpc.montecarlo.loop.simulate_run`) in this process: the reference.
``jax``
    :mod:`smpc.montecarlo.jax_runner`, for fixed-computation controllers (a saturated linear law,
    e.g. LQR, with a steady-state Kalman filter or the true state) on a linear plant. Runs are
    simulated in batches of ``chunk_size`` runs (default: :func:`~smpc.montecarlo.runners.jax.jax_chunk`,
    256 to 2048, fixed when
    the study is created; run ``i`` is always in batch ``i // chunk_size``, padded, so that resumed or
    extended studies are bit-identical), pipelined (a batch computes while the next one's inputs
    are drawn), and each batch's runs are stored as it ends.
``batch``
    :mod:`smpc.montecarlo.batch`, for memoryless controllers that answer many states in one call
    (``controller.batch_policy()``, e.g. the compiled offline-tightened QP SMPC) on a linear plant:
    runs in groups of ``chunk_size`` (run ``i`` is in group ``i // chunk_size``, padded, as for ``jax``;
    default: :func:`~smpc.montecarlo.runners.batch.batch_chunk`, at most 256, fixed when the study is
    created), one policy call per
    time step of a group; with ``workers > 1`` the groups are spread over a process pool (one compiled
    controller per worker). A study's group sizes are recorded in study.json (``chunk_sizes``) and
    reused when it is resumed or extended, whatever ``workers`` is then.
``process``
    A :class:`concurrent.futures.ProcessPoolExecutor` with the ``spawn`` context and ``workers``
    processes; each worker builds (compiles) every controller of the study once, in its
    initializer, and runs chunks of run indices; the parent stores each chunk's runs as it returns.
    Without ``chunk_size`` the chunks follow the runs' cost
    (:class:`~smpc.montecarlo.runners.pool.AdaptiveRuns`: one run first, then about
    :data:`~smpc.montecarlo.runners.pool.TASK_TARGET_S` seconds of runs per chunk), so a kill loses little work; the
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

Each runner is a module of :mod:`smpc.montecarlo.runners` behind the
:class:`~smpc.montecarlo.runners.base.Runner` interface; the engine looks them up in
:data:`~smpc.montecarlo.runners.RUNNER_TABLE`.

Resumption: runs already in the store are skipped; the results file is assembled from the
stored runs in index order, so an interrupted and resumed study (same runner) writes the same
bytes as an uninterrupted one.
"""

from __future__ import annotations

import platform
import sys
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

from tqdm.auto import tqdm

from smpc.errors import ValidationError
from smpc.montecarlo.assembly import assemble
from smpc.montecarlo.config import Study
from smpc.montecarlo.loop import ClosedLoop, build_closed_loop, build_plant
from smpc.montecarlo.noise import check_noise_size
from smpc.montecarlo.registry import PlantModel, resolve_controller, resolve_plant
from smpc.montecarlo.resolved import ResolvedStudy
from smpc.montecarlo.runners import RUNNER_TABLE, RunContext
from smpc.montecarlo.runners.batch import BATCH_CHUNK
from smpc.montecarlo.runners.jax import JAX_CHUNK, JAX_CHUNK_MAX
from smpc.montecarlo.store import StudyStore, write_json

__all__ = ["BATCH_CHUNK", "JAX_CHUNK", "JAX_CHUNK_MAX", "RUNNERS", "ResolvedStudy", "StudyOutcome", "assemble",
           "default_versions", "resolve_study", "run_study", "runner_names"]


def runner_names() -> tuple[str, ...]:
    """The values of ``run_study(runner=...)`` (and ``smpc mc run --runner``): ``auto``, then the runners of
    :data:`~smpc.montecarlo.runners.RUNNER_TABLE` as it is now, in its order."""
    return ("auto", *RUNNER_TABLE)


RUNNERS = runner_names()  # as the table was at import
#: under ``auto``, the runners a controller gets when it accepts them, in this order (then Dask, process, serial)
AUTO_FIRST = ("jax", "batch")
#: group sizes of studies whose study.json predates the recorded ``chunk_sizes``
_LEGACY_CHUNKS = {"jax": 256, "batch": 64}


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


# --------------------------------------------------------------------------- the study
def _check_run_options(runner: str, mp_context: str, workers: int | None, chunk_size: int | None,
                       scheduler: Any) -> None:
    """The options of :func:`run_study` that do not depend on the study (errors name the field)."""
    known = runner_names()
    if runner not in known:
        raise ValidationError("runner", f"expected one of {', '.join(known)}, got {runner!r}")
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
    ``auto`` the first of :data:`AUTO_FIRST` it accepts, then Dask / process pool / serial (module docstring)."""
    chosen: dict[str, str] = {}
    for name, loop in loops.items():
        if runner != "auto":
            r = RUNNER_TABLE[runner]
            if not r.accepts(loop):
                raise ValidationError("runner", f"controller {name!r} {r.requirement}")
            chosen[name] = runner
            continue
        first = [k for k in AUTO_FIRST if RUNNER_TABLE[k].accepts(loop)]
        chosen[name] = first[0] if first else ("dask" if scheduler is not None
                                               else ("process" if (workers or 1) > 1 else "serial"))
    return chosen


def _chunk_sizes(store: StudyStore, study: Study, workers: int | None, chunk_size: int | None) -> dict[str, int]:
    """Group sizes of the runners with fixed groups (JAX, batch): ``chunk_size`` when given, else those the
    study was created with (a resumed or extended study keeps its grouping, hence its results bit for bit),
    else the runners' defaults for a new study."""
    old = store.previous_meta()
    grouped = {k: r.default_chunk(study.runs, workers or 1) for k, r in RUNNER_TABLE.items()}
    if old is None:
        chunks = {k: int(c) for k, c in grouped.items() if c is not None}
    else:
        chunks = dict(old.get("chunk_sizes", _LEGACY_CHUNKS))
    if chunk_size is not None:
        chunks = {k: chunk_size for k, c in grouped.items() if c is not None}
    return chunks


def _dispatch(ctx: RunContext, todo: dict[str, list[int]], chosen: dict[str, str]) -> None:
    """Run the unfinished runs ``todo`` of each controller with its runner: the per-controller runners
    (serial, JAX) in the study's order, then each pooled runner (batch, process pool, Dask: table order)
    over all the controllers it holds."""
    for name in ctx.loops:
        r = RUNNER_TABLE[chosen[name]]
        if todo[name] and not r.pooled:
            r.run(ctx, {name: todo[name]})
    for key, r in RUNNER_TABLE.items():
        mine = {name: todo[name] for name in ctx.loops if chosen[name] == key and todo[name]}
        if r.pooled and mine:
            r.run(ctx, mine)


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
        ctx = RunContext(resolved, loops, store, bar, workers, scheduler, chunk_size, chunks, mp_context)
        _dispatch(ctx, todo, chosen)
    finally:
        bar.close()
    summary = assemble(resolved, store, loops, model, versions=vers, backends=backends, confidence=confidence)
    summary["runners"] = chosen
    write_json(store.summary_path, summary)
    return StudyOutcome(store.root, store.results_path, store.summary_path, store.timings_path, summary,
                        {k: len(v) for k, v in todo.items()}, chosen)
