"""smpc_cli: the ``smpc`` command line, composed from the command groups of :mod:`experiments` and :mod:`paper_figs`.

It is the one package above both: :mod:`paper_figs` imports :mod:`experiments` (the studies whose figures
it draws), so the parser that holds the commands of both lives here and neither imports it. Each group
registers itself (``register...(subparsers)``) and imports its work lazily, so ``smpc --help`` stays fast.
Errors in user input (a bad parameter file, an unknown set) are printed as one line naming the field,
exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from smpc.errors import SMPCError

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``smpc`` console script (exposed for tests and documentation)."""
    from experiments import cli as experiments_cli
    from experiments.gap_cli import register as register_gap
    from experiments.mc_cli import register as register_mc
    from experiments.output_feedback_report import register as register_output_feedback
    from experiments.peer_report import register as register_peer
    from experiments.rt_cli import register as register_rt
    from paper_figs import cli as figs_cli

    parser = argparse.ArgumentParser(
        prog="smpc",
        description="Stochastic (chance-constrained) MPC framework with the flexible arm of Bossi (2009).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    experiments_cli.register_arm(sub)
    figs_cli.register_figs(sub)
    study_sub = experiments_cli.command_group(
        sub, "study", "run a shipped study (the flagship: chapter6)",
        "Run one of the project's studies and write its figures and JSON summary.", "study_command", "STUDY")
    figs_cli.register_chapter6(study_sub)
    experiments_cli.register_chapter6_options(study_sub)
    register_peer(study_sub)
    register_output_feedback(study_sub)
    register_mc(sub)
    register_rt(sub)
    register_gap(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``smpc`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except SMPCError as exc:
        print(f"smpc: error: {exc}", file=sys.stderr)
        return 2
