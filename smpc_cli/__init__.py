"""smpc_cli: the ``smpc`` command line, one module per command group.

It is the one package above all others: :mod:`paper_figs` imports :mod:`experiments` (the studies whose
figures it draws), so the parser that holds the commands of both lives here and neither imports it. Each
group is a module with ``register(subparsers)`` (:mod:`smpc_cli.arm`, :mod:`smpc_cli.figs`,
:mod:`smpc_cli.study`, :mod:`smpc_cli.mc`, ...) and imports its work lazily, so ``smpc --help`` stays fast.
Every error is printed as one line, ``smpc: error: FIELD: message``: a bad input (a bad parameter file, an
unknown set) names the field, exit status 2; valid input whose work failed (the C compiler, the rig, the
primary's child) names the kind, exit status 1.
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from smpc.errors import SMPCError
from smpc_cli.common import CommandFailed

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``smpc`` console script (exposed for tests and documentation)."""
    from smpc_cli import arm, figs, gap, mc, rt, study

    parser = argparse.ArgumentParser(
        prog="smpc",
        description="Stochastic (chance-constrained) MPC framework with the flexible arm of Bossi (2009).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    arm.register(sub)
    figs.register(sub)
    study.register(sub)
    mc.register(sub)
    rt.register(sub)
    gap.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``smpc`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except CommandFailed as exc:  # valid input, failed work (compiler, rig, primary): exit status 1
        print(f"smpc: error: {exc}", file=sys.stderr)
        return 1
    except SMPCError as exc:  # a ValidationError's text starts with the field it names
        print(f"smpc: error: {exc}", file=sys.stderr)
        return 2
