"""The ``smpc`` command line: one entry point, one subcommand per task.

Each subcommand has its own ``--help``. Errors in user input (a bad parameter
file, an unknown set) are printed as one line naming the field, exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence

from smpc.errors import SMPCError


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


def _cmd_figs_chapter5(args: argparse.Namespace) -> int:
    from pathlib import Path

    from paper_figs.chapter5 import make_chapter5

    out = Path(args.out)
    doc = make_chapter5(out, Path(args.json) if args.json else None, progress=not args.quiet)
    for f in doc["facts"]:
        print(f"[{'holds' if f['holds'] else 'DOES NOT HOLD'}] {f['statement']}")
    print(f"wrote {out}/chapter5.md, figures and {args.json or out / 'chapter5.json'}")
    return 0


def _cmd_study_chapter6(args: argparse.Namespace) -> int:
    from pathlib import Path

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


def _cmd_study_chapter6_options(args: argparse.Namespace) -> int:
    from experiments.chapter6_options import cmd

    return cmd(args)


def _realisation_args(p: argparse.ArgumentParser, runs: int, out: str, json_help: str) -> None:
    """The options every realisation study shares: --runs, --seed, --out, --json, --workers, --quiet."""
    p.add_argument("--runs", type=int, default=runs, metavar="R", help="noise realisations (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed (default: %(default)s)")
    p.add_argument("--out", default=out, metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--json", default=None, metavar="FILE", help=json_help)
    p.add_argument("--workers", type=int, default=None, metavar="W", help="processes (default: one per core)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (exposed for tests and documentation)."""
    parser = argparse.ArgumentParser(
        prog="smpc",
        description="Stochastic (chance-constrained) MPC framework with the flexible arm of Bossi (2009).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    arm = sub.add_parser("arm", help="the flexible-arm plant: parameters, modes, model",
                         description="Commands about the flexible-arm plant model.")
    arm_sub = arm.add_subparsers(dest="arm_command", metavar="ARM_COMMAND")
    arm_sub.required = True
    info = arm_sub.add_parser(
        "info", help="print the parameter set, J, natural frequencies and modal gains",
        description="Print the parameter set, J (3.20) and with offsets (4.2.2), the natural frequencies "
                    "in rad/s and Hz, phi'_pi(0), phi_ci(L) and the clamped-hub frequency.")
    info.add_argument("--params", default="default", metavar="NAME|FILE",
                      help="named set (default, section_4_2, table_4_11) or a .toml/.json file (default: %(default)s)")
    info.add_argument("--modes", type=int, default=3, metavar="N", help="number of flexural modes to list (default: %(default)s)")
    info.add_argument("--json", action="store_true", help="machine-readable output")
    info.set_defaults(func=_cmd_arm_info)

    figs = sub.add_parser("figs", help="regenerate the thesis figures we reproduce",
                          description="Regenerate the thesis figures, with our numbers beside the thesis's.")
    figs_sub = figs.add_subparsers(dest="figs_command", metavar="CHAPTER")
    figs_sub.required = True
    ch5 = figs_sub.add_parser(
        "chapter5", help="PD, LQR/MPC comparisons 1-5 and the sampling-time study (Figures 5.1-5.25)",
        description="Simulate the chapter 5 cases on the virtual rig; write the figures, chapter5.md and the JSON.")
    ch5.add_argument("--out", default="outputs/chapter5", metavar="DIR", help="output folder (default: %(default)s)")
    ch5.add_argument("--json", default=None, metavar="FILE", help="JSON results file (default: DIR/chapter5.json)")
    ch5.add_argument("--quiet", action="store_true", help="no progress bar")
    ch5.set_defaults(func=_cmd_figs_chapter5)

    study = sub.add_parser("study", help="run a shipped study (the flagship: chapter6)",
                           description="Run one of the project's studies and write its figures and JSON summary.")
    study_sub = study.add_subparsers(dest="study_command", metavar="STUDY")
    study_sub.required = True
    ch6 = study_sub.add_parser(
        "chapter6", help="stochastic vs nominal MPC on the arm (Figures 6.1-6.5, exit codes, thesis findings)",
        description="The example of thesis 6.6 over several noise realisations; resumable (finished runs are kept).")
    _realisation_args(ch6, 2, "outputs/chapter6", "JSON summary (default: DIR/chapter6.json)")
    ch6.set_defaults(func=_cmd_study_chapter6)
    opts = study_sub.add_parser(
        "chapter6-options", help="exit-code histograms of the terminal / first-stage options of chapter 6",
        description="Runs the flagship's SMPC under each form of the terminal and first-stage chance constraints "
                    "(experiments.chapter6_options) and writes the evidence JSON the flagship's default rests on.")
    _realisation_args(opts, 100, "outputs/chapter6_options", "evidence JSON (default: DIR/evidence.json)")
    opts.set_defaults(func=_cmd_study_chapter6_options)
    from experiments.peer_report import register as register_peer

    register_peer(study_sub)

    from experiments.gap_cli import register as register_gap
    from experiments.mc_cli import register as register_mc
    from experiments.rt_cli import register as register_rt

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


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
