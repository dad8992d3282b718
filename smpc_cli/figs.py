"""``smpc figs chapter5``: the thesis figures we reproduce, with our numbers."""

from __future__ import annotations

import argparse
from pathlib import Path

from smpc_cli.common import command_group

__all__ = ["register"]


def _cmd_figs_chapter5(args: argparse.Namespace) -> int:
    from paper_figs.chapter5 import make_chapter5

    out = Path(args.out)
    doc = make_chapter5(out, Path(args.json) if args.json else None, progress=not args.quiet)
    for f in doc["facts"]:
        print(f"[{'holds' if f['holds'] else 'DOES NOT HOLD'}] {f['statement']}")
    print(f"wrote {out}/chapter5.md, figures and {args.json or out / 'chapter5.json'}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``smpc figs chapter5`` to the top-level subparsers ``sub``."""
    figs_sub = command_group(sub, "figs", "regenerate the thesis figures we reproduce",
                             "Regenerate the thesis figures, with our numbers beside the thesis's.",
                             "figs_command", "CHAPTER")
    ch5 = figs_sub.add_parser(
        "chapter5", help="PD, LQR/MPC comparisons 1-5 and the sampling-time study (Figures 5.1-5.25)",
        description="Simulate the chapter 5 cases on the virtual rig; write the figures, chapter5.md and the JSON.")
    ch5.add_argument("--out", default="outputs/chapter5", metavar="DIR", help="output folder (default: %(default)s)")
    ch5.add_argument("--json", default=None, metavar="FILE", help="JSON results file (default: DIR/chapter5.json)")
    ch5.add_argument("--quiet", action="store_true", help="no progress bar")
    ch5.set_defaults(func=_cmd_figs_chapter5)
