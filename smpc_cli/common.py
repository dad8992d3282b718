"""What the command groups of ``smpc`` share: a group of subcommands, the realisation studies' options."""

from __future__ import annotations

import argparse

from smpc.errors import SMPCError

__all__ = ["CommandFailed", "command_group", "realisation_args"]


class CommandFailed(SMPCError):
    """A command whose input was valid but whose work failed (the C compiler, the rig, the primary's child).

    :func:`smpc_cli.main` prints it as every error, ``smpc: error: KIND: message``, with exit status 1
    (a bad input, :class:`smpc.errors.ValidationError`, is ``smpc: error: FIELD: message``, exit status 2).
    """


def realisation_args(p: argparse.ArgumentParser, runs: int, out: str, json_help: str) -> None:
    """The options every realisation study shares: --runs, --seed, --out, --json, --workers, --quiet."""
    p.add_argument("--runs", type=int, default=runs, metavar="R", help="noise realisations (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed (default: %(default)s)")
    p.add_argument("--out", default=out, metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--json", default=None, metavar="FILE", help=json_help)
    p.add_argument("--workers", type=int, default=None, metavar="W", help="processes (default: one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def command_group(sub: argparse._SubParsersAction, name: str, help: str, description: str,
                  dest: str, metavar: str) -> argparse._SubParsersAction:
    """Add the group ``name`` to the subparsers ``sub``; return its own (required) subparsers."""
    group = sub.add_parser(name, help=help, description=description)
    group_sub = group.add_subparsers(dest=dest, metavar=metavar)
    group_sub.required = True
    return group_sub
