"""The case type of the gap benchmark (:mod:`experiments.gap_benchmark`), shared by its generators.

A :class:`BenchmarkCase` names one diagnosis problem: the effect in the logs, its parameters and seed, the
candidate library offered, the right verdict and which simulator writes the logs. The virtual rig's cases
are listed by :func:`experiments.gap_benchmark.benchmark_cases`, the independent arm's by
:func:`experiments.gap_independent.independent_cases`; both import the type from here, so neither module
imports the other for it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

__all__ = ["BenchmarkCase"]


@dataclass(frozen=True)
class BenchmarkCase:
    """One diagnosis problem of the benchmark.

    Attributes
    ----------
    name : str
    effect : str or None
        The effect present in the rig (None: no effect; several joined by ``+``: a pair, ``kind="pair"``).
    params : dict
        Its parameters (a pair's under each effect's id); an independent case's may also carry ``sensors`` and
        ``log`` (sample rate, excitation: :func:`experiments.gap_independent.log_settings`).
    seed : int
    library : tuple of str
        Candidate effects offered to the diagnosis.
    expected : str
        The right verdict: the effect id, ``none`` or ``unexplained``; for a pair both ids joined by ``+`` (right:
        both accepted and nothing else).
    kind : {"effect", "none", "withheld", "pair"}
        ``withheld``: the effect is not in the candidate library (removed from it, or outside it); ``pair``: two
        effects in one log.
    generator : {"rig", "independent"}
        Which simulator makes the logs: the virtual rig (:func:`make_experiment`) or the independent arm
        (:mod:`experiments.gap_independent`).
    """

    name: str
    effect: str | None
    params: dict[str, Any]
    seed: int
    library: tuple[str, ...]
    expected: str
    kind: str
    generator: str = "rig"
