"""The experiments' own top-level commands of ``smpc``: ``arm info`` and ``study chapter6-options``.

The parser that holds them, beside the figure commands of :mod:`paper_figs` and the groups that have
their own modules (``mc_cli``, ``rt_cli``, ``gap_cli``, ``peer_report``), is composed in
:mod:`smpc_cli` (entry point ``smpc``), so this package never imports :mod:`paper_figs`.
"""

from __future__ import annotations

import argparse
import json

__all__ = ["command_group", "register_arm", "register_chapter6_options", "realisation_args"]


def _cmd_arm_info(args: argparse.Namespace) -> int:
    from experiments.arm_info import arm_info, format_arm_info
    from experiments.versions import versions

    info = arm_info(args.params, args.modes)
    if args.json:
        info["versions"] = versions()
        print(json.dumps(info, indent=2))
    else:
        print(format_arm_info(info))
    return 0


def _cmd_study_chapter6_options(args: argparse.Namespace) -> int:
    from experiments.chapter6_options import cmd

    return cmd(args)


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


def register_arm(sub: argparse._SubParsersAction) -> None:
    """Add ``smpc arm info`` to the top-level subparsers ``sub``."""
    arm_sub = command_group(sub, "arm", "the flexible-arm plant: parameters, modes, model",
                            "Commands about the flexible-arm plant model.", "arm_command", "ARM_COMMAND")
    info = arm_sub.add_parser(
        "info", help="print the parameter set, J, natural frequencies and modal gains",
        description="Print the parameter set, J (3.20) and with offsets (4.2.2), the natural frequencies "
                    "in rad/s and Hz, phi'_pi(0), phi_ci(L) and the clamped-hub frequency.")
    info.add_argument("--params", default="default", metavar="NAME|FILE",
                      help="named set (default, section_4_2, table_4_11) or a .toml/.json file (default: %(default)s)")
    info.add_argument("--modes", type=int, default=3, metavar="N", help="number of flexural modes to list (default: %(default)s)")
    info.add_argument("--json", action="store_true", help="machine-readable output")
    info.set_defaults(func=_cmd_arm_info)


def register_chapter6_options(study_sub: argparse._SubParsersAction) -> None:
    """Add ``smpc study chapter6-options`` to the ``study`` subparsers ``study_sub``."""
    opts = study_sub.add_parser(
        "chapter6-options", help="exit-code histograms of the terminal / first-stage options of chapter 6",
        description="Runs the flagship's SMPC under each form of the terminal and first-stage chance constraints "
                    "(experiments.chapter6_options) and writes the evidence JSON the flagship's default rests on.")
    realisation_args(opts, 100, "outputs/chapter6_options", "evidence JSON (default: DIR/evidence.json)")
    opts.set_defaults(func=_cmd_study_chapter6_options)
