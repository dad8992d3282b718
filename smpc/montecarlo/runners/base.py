"""The interface of a Monte Carlo runner (:data:`smpc.montecarlo.runners.RUNNER_TABLE`).

A runner executes the unfinished runs of some controllers of a study and streams each run's store
arrays to the study's store as they finish; :func:`smpc.montecarlo.engine.run_study` chooses one per
controller (``runner=``, or ``auto``) and calls it with a :class:`RunContext`. Adding a runner: a
module with a class that has these members, and its entry in the table.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from smpc.montecarlo.loop import ClosedLoop
from smpc.montecarlo.store import StudyStore

if TYPE_CHECKING:
    from smpc.montecarlo.resolved import ResolvedStudy

__all__ = ["AnyLoopRunner", "RunContext", "Runner"]


@dataclass(frozen=True)
class RunContext:
    """What a runner gets from :func:`~smpc.montecarlo.engine.run_study`.

    Attributes
    ----------
    resolved : ResolvedStudy
        The study with its factories' import paths (what travels to workers).
    loops : dict
        Controller name -> its closed loop, built in this process.
    store : StudyStore
        Where the runs go (``write_run`` / ``write_runs``).
    bar : tqdm
        Progress bar, updated by runs stored.
    workers : int or None
        ``run_study``'s ``workers`` as given.
    scheduler : str, distributed.Client or None
        The Dask scheduler.
    chunk_size : int or None
        ``run_study``'s ``chunk_size`` as given (runs per task of the pool and Dask runners).
    chunks : dict
        Runner name -> the study's fixed group size (study.json ``chunk_sizes``: ``jax``, ``batch``).
    mp_context : str
        Start method of process pools.
    """

    resolved: ResolvedStudy
    loops: dict[str, ClosedLoop]
    store: StudyStore
    bar: Any
    workers: int | None
    scheduler: Any
    chunk_size: int | None
    chunks: dict[str, int]
    mp_context: str


@runtime_checkable
class Runner(Protocol):
    """One way of executing a study's runs.

    Attributes
    ----------
    name : str
        The ``runner=`` value (and the key in the table).
    pooled : bool
        False: called once per controller, in the study's order (``serial``, ``jax``); True: called
        once with all the controllers it runs, after those (``batch``, ``process``, ``dask``: their
        workers take the controllers' tasks together).
    requirement : str
        Why a controller it does not :meth:`accept` cannot use it (the error when asked by name).
    """

    name: str
    pooled: bool
    requirement: str

    def accepts(self, loop: ClosedLoop) -> bool:
        """Whether the controller of ``loop`` can run here."""

    def default_chunk(self, runs: int, workers: int) -> int | None:
        """The fixed group size of a new study of ``runs`` runs (recorded in study.json, kept when it is
        resumed), or None when the runner has no fixed groups."""

    def run(self, ctx: RunContext, todo: dict[str, list[int]]) -> None:
        """Execute the runs ``todo`` (controller -> run indices, none empty) and store them."""


class AnyLoopRunner:
    """The defaults of a runner that takes every controller and has no fixed groups (serial, process,
    Dask): a base for :class:`Runner` implementations."""

    requirement = ""

    def accepts(self, loop: ClosedLoop) -> bool:
        return True

    def default_chunk(self, runs: int, workers: int) -> int | None:
        return None
