"""The ``smpc gap`` command group: ``gap diagnose`` and ``gap benchmark``.

Wire it into :mod:`smpc_cli` with ``register(sub)`` on the top-level
subparsers object. Each command returns an int exit code (0: done; user-input
errors are raised as :class:`smpc.errors.ValidationError` for the CLI's
one-line handler, exit 2).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

__all__ = ["register", "cmd_diagnose", "cmd_benchmark", "cmd_table412"]


def cmd_diagnose(args: argparse.Namespace) -> int:
    """``smpc gap diagnose TRAIN.csv [...] --test TEST.csv [...] --base linear|full [--noise-log REST.csv]
    [--json OUT] [--report DIR]``."""
    from experiments.versions import versions
    from plants.flexible_arm.gap_library import ArmCandidateLibrary
    from plants.flexible_arm.gap_log_data import gap_data_from_log
    from plants.flexible_arm.logs import read_log
    from smpc.errors import ValidationError
    from smpc.gap import GapConfig, diagnose
    from smpc.gap.noise import noise_from_rest

    if not args.test:
        raise ValidationError("--test", "give at least one held-out log (a different experiment from the training logs)")
    train_paths = [Path(p) for p in args.train]
    test_paths = [Path(p) for p in args.test]
    shared = {p.resolve() for p in train_paths} & {p.resolve() for p in test_paths}
    if shared:
        raise ValidationError("--test", f"{sorted(str(s) for s in shared)[0]} is also a training log; held-out logs must be other experiments")
    train = [gap_data_from_log(read_log(p), p.stem) for p in train_paths]
    test = [gap_data_from_log(read_log(p), p.stem) for p in test_paths]
    noise = None
    if args.noise_log:
        rest_paths = [Path(p) for p in args.noise_log]
        both = {p.resolve() for p in rest_paths} & ({p.resolve() for p in train_paths} | {p.resolve() for p in test_paths})
        if both:
            raise ValidationError("--noise-log", f"{sorted(str(s) for s in both)[0]} is also a diagnosed log; give a log "
                                                 "recorded at rest")
        rest = [gap_data_from_log(read_log(p), p.stem) for p in rest_paths]
        noise = noise_from_rest(rest, train[0].output_names)
    effects = None
    if args.candidates:
        effects = [e.strip() for e in args.candidates.split(",") if e.strip()]
    lib = ArmCandidateLibrary(args.params, args.base, effects)
    cfg = GapConfig(segment_s=args.segment, alpha=args.alpha, correction=args.correction,
                    rank_without_gap=args.rank_without_gap)
    d = diagnose(train, test, lib, cfg, noise)
    doc = d.as_dict()
    doc["library"] = lib.describe()
    doc["train"] = [str(p) for p in train_paths]
    doc["test"] = [str(p) for p in test_paths]
    doc["versions"] = versions()
    print(f"verdict: {d.verdict}")
    print(f"why: {d.reason}")
    print(f"held-out gap before: {d.gap_before:.4g} (noise floor {d.gap_floor:.3g}; {d.metric})")
    if d.noise:
        chans = ", ".join(f"{ch} sd {c['std']:.3g}" + (f" AR({c['order']})" if c["order"] else " white")
                          for ch, c in d.noise["channels"].items())
        print(f"noise: {d.noise['source']} ({chans})")
    if d.detectable:
        print("detectable excess [floor units]: " + ", ".join(f"{ch} {x:.3g}" for ch, x in d.detectable.items()))
    for s in d.steps:
        print(f"after {' + '.join(s.effects)}: {s.gap_after:.4g} (shrink {100 * s.shrink:.1f} %, closes {100 * s.closure:.1f} % to the floor)")
    for r in d.ranking[:5]:
        print(f"  {r.effect:<20} gap {r.gap_after:.4g}  shrink {100 * r.shrink:6.1f} %  {'accepted' if r.accepted else ''}")
    for a, b in d.confounded:
        print(f"confounded: {a} ~ {b}: {d.separating.get(f'{a}|{b}', '')}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(doc, indent=2, default=float) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    if args.report:
        from smpc.gap.report import write_report

        md = write_report(d, args.report)
        print(f"wrote {md}")
    return 0


def _draws(text: str | None) -> tuple[int, ...] | None:
    """``--draws K[,K]`` as seed indices (``None`` where not given), or a ValidationError naming the option."""
    from smpc.errors import ValidationError

    if text is None:
        return None
    try:
        out = tuple(int(k) for k in text.split(","))
    except ValueError:
        out = ()
    if not out or min(out) < 1 or len(set(out)) != len(out):
        raise ValidationError("--draws", f"expected distinct integers >= 1 joined by commas (e.g. 2,3), got {text!r}")
    return out


def cmd_benchmark(args: argparse.Namespace) -> int:
    """``smpc gap benchmark [--generator rig|independent] [--set default|extended] [--cases GLOB] [--draws K,K]
    [--quick] [--workers N] [--screen-top N] [--json OUT] [--effects a,b]``."""
    from experiments.gap_benchmark import benchmark_cases, format_benchmark, run_benchmark, select_cases
    from experiments.versions import versions
    from smpc.errors import ValidationError

    effects = [e.strip() for e in args.effects.split(",")] if args.effects else None
    draws = _draws(args.draws)
    if args.screen_top < 1:
        raise ValidationError("--screen-top", f"expected an integer >= 1, got {args.screen_top}")
    if args.set == "extended":
        if args.generator != "independent":
            raise ValidationError("--set", "extended is a set of the independent generator: add --generator independent")
        for flag, given in (("--quick", args.quick), ("--validation", args.validation), ("--effects", effects)):
            if given:
                raise ValidationError(flag, "has no meaning with --set extended (select its cases with --cases GLOB)")
        from experiments.gap_independent_extended import extended_cases

        cases = extended_cases(draws)
    elif draws is not None:
        raise ValidationError("--draws", "is an option of --set extended (the other sets name their seeds)")
    elif args.generator == "independent":
        from experiments.gap_independent import independent_cases

        if args.validation:
            raise ValidationError("--validation", "has no meaning with --generator independent (its seeds are its own)")
        cases = (independent_cases(seeds=(1,), magnitudes=(1,), n_none=1, effects=effects, forms=False) if args.quick
                 else independent_cases(effects=effects))
    elif args.quick:
        cases = benchmark_cases(seeds=(1,), magnitudes=(1,), n_none=2, withheld=("torsional_mode",), effects=effects)
    elif args.validation:
        from experiments.gap_benchmark import VALIDATION

        cases = benchmark_cases(effects=effects, seeds=VALIDATION["seeds"], none_start=VALIDATION["none_start"])
    else:
        cases = benchmark_cases(effects=effects)
    cases = select_cases(cases, args.cases)

    t_start = time.monotonic()
    count = [0]
    width = max(34, *(len(c.name) for c in cases))

    def show(r: dict) -> None:
        count[0] += 1
        if not args.quiet:
            el = time.monotonic() - t_start
            eta = el / count[0] * (len(cases) - count[0])  # upper bound when cases were resumed
            print(f"[{count[0]}/{len(cases)} ETA {eta / 60:.0f} min] {r['case']:<{width}} expected {r['expected']:<20} "
                  f"verdict {r['verdict']:<20} {'ok ' if r['correct'] else 'BAD'} ({r['seconds_diagnose']:.0f} s)",
                  flush=True)

    from smpc.gap import GapConfig

    # forward selection tries --screen-top additions per step (default 1; `smpc gap diagnose` and GapConfig() try 3):
    # the benchmark's saved figures, pairs included, are for 1, kept from issue 17 for the run time
    summary = run_benchmark(cases, gap_cfg=GapConfig(screen_top=args.screen_top), workers=args.workers, progress=show,
                            store=args.store)
    summary["versions"] = versions()
    summary["set"] = args.set
    summary["cases_pattern"] = args.cases
    summary["draws"] = list(draws) if draws is not None else None
    print(format_benchmark(summary))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(summary, indent=2, default=float) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return 0


def cmd_table412(args: argparse.Namespace) -> int:
    """``smpc gap table412 [--out DIR]``: what Table 4.12's end angles can tell (experiments.gap_table412)."""
    from experiments.gap_table412 import analyse_table_4_12, format_table_4_12, write_table_4_12

    if args.out:
        print(f"wrote {write_table_4_12(args.out)}")
    else:
        print(format_table_4_12(analyse_table_4_12()), end="")
    return 0


def register(subparsers: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add the ``gap`` command group (``gap diagnose``, ``gap benchmark``) to ``subparsers``."""
    gap = subparsers.add_parser("gap", help="sim-to-real gap diagnosis: where, which effect, how far",
                                description="Diagnose the gap between logged rig data and the control model.")
    gsub = gap.add_subparsers(dest="gap_command", metavar="GAP_COMMAND")
    gsub.required = True
    dg = gsub.add_parser(
        "diagnose", help="localise the gap, attribute it to a candidate effect, measure how far it shrinks",
        description="Compare logs with the model driven by the same logged input (multiple shooting), fit each "
                    "candidate effect on the training logs and rank them on the held-out logs.")
    dg.add_argument("train", nargs="+", metavar="TRAIN.csv", help="training logs (interchange CSV t,u,theta,w_tip[,ref])")
    dg.add_argument("--test", action="append", default=[], metavar="TEST.csv",
                    help="held-out log, another experiment (repeat for several)")
    dg.add_argument("--base", choices=("linear", "full"), default="linear",
                    help="control model: linear (one mode, saturation, no friction) or full (plus the thesis's friction) "
                         "(default: %(default)s)")
    dg.add_argument("--params", default="default", metavar="NAME|FILE", help="parameter set or file (default: %(default)s)")
    dg.add_argument("--candidates", default=None, metavar="ID,ID", help="restrict the candidate library (default: all twelve)")
    dg.add_argument("--segment", type=float, default=0.5, metavar="S", help="multiple-shooting segment [s] (default: %(default)s)")
    dg.add_argument("--alpha", type=float, default=0.01, help="level of the corrected tests (default: %(default)s)")
    dg.add_argument("--correction", choices=("holm", "bh"), default="holm", help="multiple-comparison correction (default: %(default)s)")
    dg.add_argument("--noise-log", action="append", default=[], metavar="REST.csv",
                    help="a short log with the rig at rest (sensors on, no motion; repeat for several): the channels' "
                         "noise model is fitted to it instead of being estimated from the diagnosed logs")
    dg.add_argument("--rank-without-gap", action="store_true",
                    help="fit and rank the candidates also when there is no material gap (the verdict is 'none' either way)")
    dg.add_argument("--json", default=None, metavar="OUT.json", help="write the results as JSON")
    dg.add_argument("--report", default=None, metavar="DIR", help="write report.md and figures into DIR")
    dg.set_defaults(func=cmd_diagnose)
    bm = gsub.add_parser("benchmark", help="regenerate the withheld-effect benchmark and score the diagnosis",
                         description="Generate logs with the virtual rig (each effect withheld from the model, no-effect "
                                     "logs, library-withheld logs), diagnose them, print the confusion matrix.")
    bm.add_argument("--quick", action="store_true", help="one seed, one magnitude (a smoke run)")
    bm.add_argument("--validation", action="store_true",
                    help="the same cases with a second, disjoint set of seeds (checks thresholds set on the default run)")
    bm.add_argument("--effects", default=None, metavar="ID,ID", help="only these effect ids")
    bm.add_argument("--generator", choices=("rig", "independent"), default="rig",
                    help="rig: logs of the virtual rig, whose effects the candidates share; independent: logs of a "
                         "second simulator of the arm with its own code and effect forms (default: %(default)s)")
    bm.add_argument("--set", choices=("default", "extended"), default="default",
                    help="default: the case set results are compared on; extended (--generator independent): other "
                         "rates and excitations, coloured/quantised/humming sensor noise, pairs of effects, backlash "
                         "seen from either side, a second effect outside the library (default: %(default)s)")
    bm.add_argument("--draws", default=None, metavar="K[,K]",
                    help="with --set extended: every case drawn again at these seed indices (its name's /sN becomes "
                         "/sK: the same effects and log configuration under new noise and schedules)")
    bm.add_argument("--cases", default=None, metavar="GLOB[,GLOB]",
                    help="only the cases whose name matches (shell-style, e.g. 'ind:pair:*'; commas join patterns)")
    bm.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="processes (default: %(default)s)")
    bm.add_argument("--screen-top", type=int, default=1, metavar="N",
                    help="additions forward selection tries per step (GapConfig.screen_top; `gap diagnose` uses 3); "
                         "the saved benchmark figures are for the default, %(default)s")
    bm.add_argument("--json", default=None, metavar="OUT.json", help="write the summary and every case as JSON")
    bm.add_argument("--quiet", action="store_true", help="no per-case lines")
    bm.add_argument("--store", default=None, metavar="DIR",
                    help="keep each finished case in DIR; a rerun with the same configuration resumes there")
    bm.set_defaults(func=cmd_benchmark)
    tb = gsub.add_parser("table412", help="the thesis's own gap (Table 4.12 end angles): what can be concluded",
                         description="Significance of the thesis's open-loop rotation gap, static-distortion tests, "
                                     "and what end angles cannot tell (needs logs for smpc gap diagnose).")
    tb.add_argument("--out", default=None, metavar="DIR", help="write table412.md and table412.json into DIR")
    tb.set_defaults(func=cmd_table412)
