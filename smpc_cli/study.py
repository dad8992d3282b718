"""``smpc study ...``: the project's studies (the flagship ``chapter6``, ``chapter6-options``, ``peer``, ``output-feedback``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from smpc_cli.common import command_group, realisation_args

__all__ = ["register"]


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


def _cmd_study_chapter6_options(args: argparse.Namespace) -> int:
    from experiments.chapter6_options import cmd

    return cmd(args)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``study`` group and its studies to the top-level subparsers ``sub``."""
    study_sub = command_group(
        sub, "study", "run a shipped study (the flagship: chapter6)",
        "Run one of the project's studies and write its figures and JSON summary.", "study_command", "STUDY")
    ch6 = study_sub.add_parser(
        "chapter6", help="stochastic vs nominal MPC on the arm (Figures 6.1-6.5, exit codes, thesis findings)",
        description="The example of thesis 6.6 over several noise realisations; resumable (finished runs are kept).")
    realisation_args(ch6, 20, "outputs/chapter6", "JSON summary (default: DIR/chapter6.json)")
    ch6.set_defaults(func=_cmd_study_chapter6)
    opts = study_sub.add_parser(
        "chapter6-options", help="exit-code histograms of the terminal / first-stage options of chapter 6",
        description="Runs the flagship's SMPC under each form of the terminal and first-stage chance constraints "
                    "(experiments.chapter6_options) and writes the evidence JSON the flagship's default rests on.")
    realisation_args(opts, 100, "outputs/chapter6_options", "evidence JSON (default: DIR/evidence.json)")
    opts.set_defaults(func=_cmd_study_chapter6_options)
    _register_peer(study_sub)
    _register_output_feedback(study_sub)


def _register_peer(study_sub: argparse._SubParsersAction) -> None:
    """Add ``smpc study peer`` to the ``study`` subcommands."""
    from experiments.peer_study import SCENARIOS, PeerConfig

    p = study_sub.add_parser(
        "peer", help="our SMPCs beside ampyc's on ampyc's own linear example (Gaussian, uniform, two-point noise)",
        description="Our Cantelli SMPCs (SDP, tightened QP) and ampyc 0.0.3's PRS and constraint-tightening SMPCs "
                    "on the segway of ampyc's sim_SMPC notebook, the same noise for all; resumable (finished runs "
                    "are kept). Needs the optional extra 'peer' (ampyc).")
    p.add_argument("--runs", type=int, default=500, metavar="R", help="runs per noise law (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed (default: %(default)s)")
    p.add_argument("--laws", default=",".join(PeerConfig().laws), metavar="L,..", help="noise laws (default: %(default)s)")
    p.add_argument("--controllers", default=",".join(PeerConfig().controllers), metavar="C,..",
                   help="controller kinds (default: %(default)s)")
    p.add_argument("--scenario", default="notebook", choices=sorted(SCENARIOS),
                   help="plant: ampyc's notebook, or its variant with a binding velocity bound (default: %(default)s)")
    p.add_argument("--two-point-q", type=float, default=0.1, metavar="Q",
                   help="probability of the two-point law's kick sqrt((1-q)/q) sigma (default: %(default)s)")
    p.add_argument("--out", default="outputs/peer", metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--json", default=None, metavar="FILE", help="JSON summary (default: DIR/peer.json)")
    p.add_argument("--workers", type=int, default=1, metavar="W", help="processes (default: %(default)s)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--no-run", action="store_true", help="summarise the runs stored so far, simulate nothing")
    p.set_defaults(func=_cmd_study_peer)


def _cmd_study_peer(args: argparse.Namespace) -> int:
    from experiments.peer_report import make_peer
    from experiments.peer_study import SCENARIOS, PeerConfig

    config = PeerConfig(runs=args.runs, seed=args.seed, laws=tuple(s for s in args.laws.split(",") if s),
                        controllers=tuple(s for s in args.controllers.split(",") if s),
                        two_point_q=args.two_point_q, plant=SCENARIOS[args.scenario])
    doc = make_peer(config, Path(args.out), Path(args.json) if args.json else None, workers=args.workers,
                    progress=not args.quiet, simulate=not args.no_run)
    for law, s in doc["laws"].items():
        for c, r in s["controllers"].items():
            print(f"[{law}] {c}: {'holds p' if r['holds_p'] else 'DOES NOT HOLD p'}; joint worst step "
                  f"{r['joint_state']['p_hat']:.3f}; cost {r['cost']['mean']:.2f}; "
                  f"step {r['step_time_ms']['median']:.1f} ms median; fallback {100 * r['fallback_steps']:.2f} %")
    print(f"wrote {args.out}/peer.md, {args.out}/peer.png and {args.json or Path(args.out) / 'peer.json'}")
    return 0


def _register_output_feedback(study_sub: argparse._SubParsersAction) -> None:
    """Add ``smpc study output-feedback`` to the ``study`` subcommands."""
    from experiments.output_feedback_study import ALL_SCENARIOS, CONTROLLERS, OFStudyConfig
    from experiments.peer_study import LAWS

    p = study_sub.add_parser(
        "output-feedback", help="perfect-state, certainty-equivalent and output-feedback SMPC on a position-only segway "
                                "or the arm on the virtual rig",
        description="The peer segway measured through its position only, or the flexible arm on the virtual rig with "
                    "its sensor chain (hub and gauge noise, 16-bit ADC, input delay), a steady-state Kalman filter in the loop; "
                    "per controller the violation of every constraint and step (Clopper-Pearson, Bonferroni) "
                    "against the design p, cost, step time and exit codes, on the same noise for all.")
    p.add_argument("--runs", type=int, default=1000, metavar="R", help="Monte Carlo runs (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="root seed (default: %(default)s)")
    p.add_argument("--scenario", default=OFStudyConfig().scenario, choices=ALL_SCENARIOS, metavar="NAME",
                   help=f"plant scenario, one of {list(ALL_SCENARIOS)} (default: %(default)s)")
    p.add_argument("--law", default="gaussian", choices=LAWS, help="noise law of w, v and the initial error (default: %(default)s)")
    p.add_argument("--p", type=float, default=OFStudyConfig().probability, metavar="P", help="design p (default: %(default)s)")
    p.add_argument("--measurement-std-deg", type=float, default=OFStudyConfig().measurement_std_deg, metavar="DEG",
                   help="segway scenarios: position measurement noise std [deg] (default: %(default)s)")
    p.add_argument("--two-point-q", type=float, default=None, metavar="Q",
                   help="kick probability of the two-point law (default: the design p)")
    p.add_argument("--controllers", default=",".join(CONTROLLERS), metavar="C,..", help="controllers (default: all)")
    p.add_argument("--out", default="outputs/output_feedback", metavar="DIR", help="output folder (default: %(default)s)")
    p.add_argument("--json", default=None, metavar="FILE", help="JSON summary (default: DIR/output_feedback.json)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_study_output_feedback)


def _cmd_study_output_feedback(args: argparse.Namespace) -> int:
    from experiments.output_feedback_report import make_study
    from experiments.output_feedback_study import OFStudyConfig

    config = OFStudyConfig(runs=args.runs, seed=args.seed, scenario=args.scenario, law=args.law, probability=args.p,
                           measurement_std_deg=args.measurement_std_deg, two_point_q=args.two_point_q,
                           controllers=tuple(s for s in args.controllers.split(",") if s))
    doc = make_study(config, Path(args.out), Path(args.json) if args.json else None, progress=not args.quiet)
    for c, r in doc["controllers"].items():
        w = r["worst_violation"]
        print(f"{c}: {'holds p' if r['holds_p'] else 'DOES NOT HOLD p'}; worst {w['p_hat']:.3f} "
              f"[{w['ci_low']:.3f}, {w['ci_high']:.3f}] ({w['constraint']}, step {w['step']}); cost {r['cost']['mean']:.2f}; "
              f"step {r['solve_time_ms']['median']:.2f} ms median, {r['solve_time_ms']['p99']:.2f} ms p99")
    print(f"wrote {args.out}/output_feedback.md, {args.out}/output_feedback.png and "
          f"{args.json or Path(args.out) / 'output_feedback.json'}")
    return 0
