"""The figure commands of ``smpc``: ``figs chapter5`` and ``study chapter6``, registered by :mod:`smpc_cli`."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from experiments.cli import command_group, realisation_args

__all__ = ["register_figs", "register_chapter6"]


def _cmd_figs_chapter5(args: argparse.Namespace) -> int:
    from paper_figs.chapter5 import make_chapter5

    out = Path(args.out)
    doc = make_chapter5(out, Path(args.json) if args.json else None, progress=not args.quiet)
    for f in doc["facts"]:
        print(f"[{'holds' if f['holds'] else 'DOES NOT HOLD'}] {f['statement']}")
    print(f"wrote {out}/chapter5.md, figures and {args.json or out / 'chapter5.json'}")
    return 0


def _cmd_study_chapter6(args: argparse.Namespace) -> int:
    from paper_figs.chapter6 import make_chapter6
    from smpc.validation import positive_int

    runs = positive_int("--runs", args.runs)
    out = Path(args.out)
    doc = make_chapter6(out, Path(args.json) if args.json else None, runs=runs, seed=args.seed,
                        workers=args.workers, progress=not args.quiet)
    for name, f in doc["thesis_findings"].items():
        print(f"[{'holds' if f['holds'] else 'DOES NOT HOLD'}] {name}: {f['evidence']}")
    print("exit codes:", json.dumps(doc["exit_code_counts"]))
    print(f"wrote {out}/chapter6.md, figures and {args.json or out / 'chapter6.json'}")
    return 0


def register_figs(sub: argparse._SubParsersAction) -> None:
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


def register_chapter6(study_sub: argparse._SubParsersAction) -> None:
    """Add ``smpc study chapter6`` (the flagship, Figures 6.1-6.5) to the ``study`` subparsers ``study_sub``."""
    ch6 = study_sub.add_parser(
        "chapter6", help="stochastic vs nominal MPC on the arm (Figures 6.1-6.5, exit codes, thesis findings)",
        description="The example of thesis 6.6 over several noise realisations; resumable (finished runs are kept).")
    realisation_args(ch6, 20, "outputs/chapter6", "JSON summary (default: DIR/chapter6.json)")
    ch6.set_defaults(func=_cmd_study_chapter6)
