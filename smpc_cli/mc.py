"""``smpc mc``: Monte Carlo constraint-violation studies (``mc run``, ``mc report``, ``mc list``).

Registered by :mod:`smpc_cli` (:func:`register`)::

    smpc mc run STUDY|FILE --runs R [--seed S] --out DIR [--runner NAME]
                [--workers N] [--scheduler ADDRESS] [--chunk-size N] [--set KEY=VALUE ...]
                [--report] [--quiet]
    smpc mc report DIR
    smpc mc list

``--runner NAME`` is ``auto`` or a name of the runner table (:data:`smpc.montecarlo.runners.RUNNER_TABLE`, in
its order; ``smpc mc run --help`` lists them).

``STUDY`` is a shipped study (``smpc mc list``) or a TOML file. ``--set`` overrides any field
of the study with a TOML value (``--set duration=2.0 --set process_noise.variance=[1e-3]``), so
a study can also be declared on the command line from a shipped one. Rerunning the same command
on the same ``--out`` resumes an interrupted study (finished runs are kept); a larger ``--runs``
extends it.

Pointing ``--scheduler`` at a lab cluster: start ``dask scheduler`` on one machine and
``dask worker tcp://SCHEDULER:8786`` on each compute node, in an environment where this project
(same version) and ``dask``/``distributed`` are installed; then
``smpc mc run STUDY --runs R --out DIR --scheduler tcp://SCHEDULER:8786``. The results return to
this machine's ``DIR``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from smpc.errors import ValidationError

__all__ = ["register", "load_study_arg"]


def load_study_arg(spec: str, overrides: list[str] | None = None) -> Any:
    """The study named (or the TOML file given) by ``spec``, with ``KEY=VALUE`` overrides applied."""
    from experiments.studies import study_path
    from smpc.montecarlo import load_study

    p = Path(spec)
    return load_study(p if (spec.endswith(".toml") or p.is_file()) else study_path(spec), overrides)


def _cmd_mc_run(args: argparse.Namespace) -> int:
    from experiments.versions import versions
    from smpc.montecarlo import run_study
    from smpc.montecarlo.engine import default_versions

    study = load_study_arg(args.study, args.set)
    if args.runs is not None:
        study = study.with_runs(args.runs)
    if args.seed is not None:
        study = study.with_seed(args.seed)
    out = Path(args.out) if args.out else Path("outputs") / "mc" / study.name
    vers = {**default_versions(), **versions()}
    try:
        outcome = run_study(study, out, runner=args.runner, workers=args.workers, scheduler=args.scheduler,
                            chunk_size=args.chunk_size, progress=not args.quiet, versions=vers)
    except KeyboardInterrupt:
        print(f"\ninterrupted: the finished runs are stored in {out}; rerun the same command to resume",
              file=sys.stderr)
        return 130
    s = outcome.summary
    print(f"study {s['study']}: {s['runs']} runs x {s['steps']} steps, seed {s['seed']} "
          f"(computed now: {sum(outcome.computed.values())}, resumed: "
          f"{len(s['controllers']) * s['runs'] - sum(outcome.computed.values())}; runners "
          + ", ".join(f"{k}={v}" for k, v in outcome.runners.items()) + ")")
    K = s["steps"]
    worst: dict[tuple[str, str], float] = {}
    above: dict[tuple[str, str], int] = {}
    for e in s["violation_per_step"]:
        key = (e["controller"], e["constraint"])
        worst[key] = max(worst.get(key, 0.0), e["p_hat"] if e["p_hat"] is not None else 0.0)
        above[key] = above.get(key, 0) + int(bool(e["above_design"]))
    conf = int(100 * s["confidence"])
    print(f"violation probability, {conf} % Clopper-Pearson; per step: the chance constraint P(viol. at step k) <= p; "
          "overall: violated at some step of the run")
    print(f"{'controller':<12} {'constraint':<11} {'p':>5} | {'max_k p_hat':>11} {'steps CI > p':>13} | "
          f"{'overall':>7}  {'interval':<16}")
    for v in s["violation"]:
        key = (v["controller"], v["constraint"])
        flag = "  <- per-step interval above p" if above[key] else ""
        print(f"{v['controller']:<12} {v['constraint']:<11} {v['p_design']:>5.3g} | {worst[key]:>11.3f} "
              f"{above[key]:>6} of {K:<5} | {v['p_hat']:>7.3f}  [{v['ci_low']:.3f}, {v['ci_high']:.3f}]  n={v['n']}{flag}")
    for c, e in s["exit_code_counts"].items():
        print(f"exit codes {c}: " + ("none reported" if e is None else " ".join(f"{k}:{n}" for k, n in e.items())))
    for c, f in s["failed_runs"].items():
        if f:
            print(f"failed runs {c}: {len(f)} (first: run {f[0]['run']}: {f[0]['error']})")
    print(f"wrote {outcome.summary_path}, {outcome.results_path}")
    if args.report:
        from smpc.montecarlo.report import make_report

        print(f"wrote {make_report(out)} and figures")
    return 0


def _cmd_mc_report(args: argparse.Namespace) -> int:
    from smpc.montecarlo.report import make_report

    md = make_report(args.dir)
    print(f"wrote {md} and figures in {Path(args.dir)}")
    return 0


def _cmd_mc_list(args: argparse.Namespace) -> int:
    from experiments.studies import get_study, study_names

    for name in study_names():
        try:
            s = get_study(name)
            print(f"{name:<16} {s.runs:>5} runs  {s.steps:>5} steps  {', '.join(c.name for c in s.controllers):<16} {s.description}")
        except ValidationError as exc:
            print(f"{name:<16} (invalid: {exc})")
    return 0


class _RunnerChoices:
    """``--runner``'s choices: the runner table's names (:func:`smpc.montecarlo.engine.runner_names`), read when
    argparse uses them (the help, a value given) and not when the parser is built: importing the Monte Carlo
    engine takes seconds, and every ``smpc`` command builds this parser."""

    def __iter__(self) -> Iterator[str]:
        from smpc.montecarlo.engine import runner_names

        return iter(runner_names())

    def __contains__(self, name: object) -> bool:
        return name in tuple(self)


def register(subparsers: Any) -> None:
    """Add the ``mc`` command group (``mc run``, ``mc report``, ``mc list``) to ``subparsers``."""
    mc = subparsers.add_parser("mc", help="Monte Carlo constraint-violation studies",
                               description="Monte Carlo studies: violation probabilities with exact intervals, "
                                           "exit-code histograms, metrics; resumable, batched/parallel/distributed.")
    mc_sub = mc.add_subparsers(dest="mc_command", metavar="MC_COMMAND")
    mc_sub.required = True
    run = mc_sub.add_parser(
        "run", help="run (or resume) a study and write DIR/summary.json and DIR/results.npz",
        description="Run a shipped study or a TOML study file; rerun the same command to resume after an interruption.")
    run.add_argument("study", metavar="STUDY|FILE", help="shipped study name (see 'smpc mc list') or a .toml file")
    run.add_argument("--runs", type=int, default=None, metavar="R", help="number of runs (default: the study's)")
    run.add_argument("--seed", type=int, default=None, metavar="S", help="root seed of SeedSequence (default: the study's)")
    run.add_argument("--out", default=None, metavar="DIR", help="study directory (default: outputs/mc/STUDY)")
    runner = run.add_argument(
        "--runner", default="auto",
        help="auto: JAX for fixed linear laws, batch for controllers with a batch policy (the compiled "
             "QP), else process pool with --workers > 1, else serial (default: %(default)s)")
    runner.choices = _RunnerChoices()  # set after add_argument, which would list them at once
    run.add_argument("--workers", type=int, default=None, metavar="N", help="processes of the process-pool and batch runners")
    run.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="Dask scheduler address (tcp://host:8786): run on that cluster (needs dask, distributed)")
    run.add_argument("--chunk-size", type=int, default=None, metavar="N", help="runs per task / per JAX batch")
    run.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                     help="override a study field with a TOML value, e.g. --set duration=2.0 (repeatable)")
    run.add_argument("--report", action="store_true", help="also render the plots and report.md")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_cmd_mc_run)
    rep = mc_sub.add_parser("report", help="render plots and report.md of a finished study",
                            description="Plots (violation probability vs time with the Clopper-Pearson band and p, "
                                        "exit-code and metric histograms) and a markdown summary, into DIR.")
    rep.add_argument("dir", metavar="DIR", help="the study directory")
    rep.set_defaults(func=_cmd_mc_report)
    lst = mc_sub.add_parser("list", help="list the shipped studies", description="List the shipped studies.")
    lst.set_defaults(func=_cmd_mc_list)
