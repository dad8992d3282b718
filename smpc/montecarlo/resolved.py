"""A study with its factories resolved to import paths: :class:`ResolvedStudy`, what travels to workers.

Built by :func:`smpc.montecarlo.engine.resolve_study`; read by the runners (:mod:`smpc.montecarlo.runners`),
the tasks that run in workers (:mod:`smpc.montecarlo.tasks`) and the assembly of the results
(:mod:`smpc.montecarlo.assembly`), which therefore need not import the engine.
"""

from __future__ import annotations

from dataclasses import dataclass

from smpc.montecarlo.config import Study

__all__ = ["ResolvedStudy"]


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
        """The import path of the controller ``name``'s factory."""
        return dict(self.controller_targets)[name]
