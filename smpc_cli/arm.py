"""``smpc arm info``: the flexible-arm plant's parameters, modes and model."""

from __future__ import annotations

import argparse
import json

from smpc_cli.common import command_group

__all__ = ["register"]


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


def register(sub: argparse._SubParsersAction) -> None:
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
