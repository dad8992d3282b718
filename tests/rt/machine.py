"""How disturbed the shared test VM was during a timed run: hypervisor steal from /proc/stat."""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any, Callable, TypeVar

T = TypeVar("T")

#: a run with at least this share of stolen CPU time is "disturbed": its deadlines say nothing about the loop
STEAL_DISTURBED = 0.05


def cpu_ticks() -> tuple[int, int]:
    """(steal, total) jiffies of all CPUs from /proc/stat ((0, 0) where it is not readable)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return 0, 0
    v = [int(f) for f in fields[:8]]
    return (v[7] if len(v) > 7 else 0), sum(v)


def steal_share(before: tuple[int, int], after: tuple[int, int]) -> float:
    """Share of the CPU time between two :func:`cpu_ticks` readings that the hypervisor stole."""
    dt = after[1] - before[1]
    return (after[0] - before[0]) / dt if dt > 0 else 0.0


def attempts_until(run: Callable[[int], T], good: Callable[[T], bool], attempts: int = 3) -> tuple[T, list[float]]:
    """Run ``run(i)`` up to ``attempts`` times until ``good`` holds; the last result and each run's steal share.

    A timed test asserts its undisturbed bound when ``good`` held in one attempt. Otherwise it must
    find every attempt disturbed (``min(steals) >= STEAL_DISTURBED``: the machine, not the code, was
    slow) and then asserts only a looser bound that still fails code that blocks or never answers.
    """
    steals: list[float] = []
    for i in range(attempts):
        before = cpu_ticks()
        r = run(i)
        steals.append(round(steal_share(before, cpu_ticks()), 3))
        if good(r):
            break
    return r, steals


def judge_disturbed(good: bool, looser: bool, steals: list[float], what: str, detail: Any) -> None:
    """The rule of :func:`attempts_until`'s tests: ``good`` (the undisturbed bound held in some attempt), or
    every attempt disturbed and ``looser`` holding, with a warning that ``what`` was not judged."""
    if good:
        return
    assert min(steals) >= STEAL_DISTURBED, (steals, detail)
    assert looser, (steals, detail)
    warnings.warn(f"{what} not judged: hypervisor steal {steals}: {detail}", stacklevel=2)
