"""``smpc rt ...``: deployment commands (C bundle, rig server). Wired into smpc_cli by ``register``.

::

    smpc rt build [--config FILE] --out DIR [--no-compile]
    smpc rt rig-server [--host 127.0.0.1] [--port 5600] [--params NAME] [--effects ID ...]
                       [--Ts 0.02] [--W 4e-4] [--seed 0] [--duration S] [--key-file FILE] [--json FILE] [--quiet]
    smpc rt bench [--states N] [--repeats R] [--seed S] [--native-solves N] [--closed-loop-runs R]
                  [--closed-loop-steps K] [--json FILE]
    smpc rt run [--rig inprocess|udp] [--host H] [--port P] [--primary none|sdp|sdp-c|ofb-c] [--fallback c|python]
                [--bundle DIR] [--duration S] [--Ts S] [--budget S] [--log FILE] [--theta0 RAD]
                [--rt-priority P] [--key-file FILE] [--json FILE]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any, Iterator

from smpc_cli.common import CommandFailed

__all__ = ["register"]


@contextlib.contextmanager
def failures_as_exit_status() -> Iterator[None]:
    """The compiler's, the rig's and the primary child's failures as :class:`CommandFailed` (exit status 1),
    the message led by the kind (``build``, ``rig``, ``primary``); a bad input stays a ``ValidationError``."""
    from rt.binding import BuildError
    from rt.primary_workers import PrimaryWorkerError
    from rt.rig import RigError

    try:
        yield
    except BuildError as exc:
        raise CommandFailed(f"build: {exc}") from exc
    except RigError as exc:
        raise CommandFailed(f"rig: {exc}") from exc
    except PrimaryWorkerError as exc:
        raise CommandFailed(f"primary: {exc}") from exc


def _build(args: argparse.Namespace) -> int:
    from rt.build import build_bundle, load_build_config

    cfg = load_build_config(args.config)
    with failures_as_exit_status():
        res = build_bundle(cfg, args.out, compile=not args.no_compile)
    info: dict[str, Any] = {"out": str(res.out), "library": str(res.library) if res.library else None,
                            "executable": str(res.executable) if res.executable else None,
                            "nv": res.controller.qp.n_variables, "nc": res.controller.qp.n_constraints,
                            "terminal_mean_only": res.controller.terminal_mean_only}
    print(json.dumps(info))
    return 0


def _rig_server(args: argparse.Namespace) -> int:
    import signal
    import threading

    from experiments.versions import versions
    from rt.rig_server import RigServerConfig, serve

    stop = threading.Event()
    old = signal.signal(signal.SIGTERM, lambda *_: stop.set())  # SIGTERM stops it cleanly: the report is written
    try:
        cfg = RigServerConfig(host=args.host, port=args.port, params=args.params, effects=tuple(args.effects or ()),
                              Ts=args.Ts, W=args.W, seed=args.seed, duration=args.duration, key_file=args.key_file)
        summary = serve(cfg, stop=stop, verbose=not args.quiet, report_path=args.json,
                        metadata={"command": "smpc rt rig-server", "versions": versions()})
    except KeyboardInterrupt:
        return 130
    finally:
        signal.signal(signal.SIGTERM, old)
    print(json.dumps({"port": summary["port"], **summary["total"]}))
    return 0


def _bench(args: argparse.Namespace) -> int:
    from experiments.benchmarks.rt_bench import format_table, run_bench

    with failures_as_exit_status():
        out = run_bench(args.states, seed=args.seed, repeats=args.repeats, native_solves=args.native_solves,
                        closed_loop_runs=args.closed_loop_runs, closed_loop_steps=args.closed_loop_steps,
                        progress=None if args.quiet else (lambda m: print(m, file=sys.stderr)))
    if not args.quiet:
        print(format_table(out), file=sys.stderr)
    text = json.dumps(out, indent=2)
    if args.json:
        Path(args.json).write_text(text + "\n")
    print(text)
    return 0


def _bundle_problem(bundle: Path) -> Any:
    """The ProblemConfig recorded in a bundle's bundle.json (ValidationError naming ``bundle``)."""
    from rt.build import ProblemConfig
    from smpc.errors import ValidationError

    info = bundle / "bundle.json"
    if not info.is_file():
        raise ValidationError("bundle", f"{bundle} has no bundle.json (write it with smpc rt build)")
    prob = json.loads(info.read_text()).get("metadata", {}).get("problem")
    if not isinstance(prob, dict):
        raise ValidationError("bundle", f"{info} does not record its problem configuration")
    try:
        return ProblemConfig(**prob)
    except TypeError as exc:
        raise ValidationError("bundle", f"{info}: {exc}") from exc


def _run(args: argparse.Namespace) -> int:
    with failures_as_exit_status():
        return _run_loop(args)


def _run_loop(args: argparse.Namespace) -> int:
    from experiments.rt_primaries import Chapter6SDP
    from rt.binding import CController, compile_shared
    from rt.build import BuildConfig, ProblemConfig, build_bundle, make_controller
    from rt.loop import make_estimator, run_loop
    from rt.rig import InProcessRig, UDPRig
    from smpc.errors import ValidationError

    tmp: tempfile.TemporaryDirectory[str] | None = None
    logdir: tempfile.TemporaryDirectory[str] | None = None
    try:
        if args.key_file is not None and args.rig != "udp":
            raise ValidationError("key_file", "--key-file authenticates the UDP link: use it with --rig udp")
        if args.bundle is not None and args.fallback != "c":
            raise ValidationError("bundle", "--bundle is the compiled fallback's: use it with --fallback c")
        if args.bundle is not None:
            problem = _bundle_problem(Path(args.bundle))
            if args.Ts is not None and abs(args.Ts - problem.Ts) > 1e-12:
                raise ValidationError("Ts", f"the bundle was built for Ts = {problem.Ts} s, got --Ts {args.Ts}")
        else:
            problem = ProblemConfig(Ts=0.02 if args.Ts is None else args.Ts)
        Ts = float(problem.Ts)
        cfg = BuildConfig(problem=problem)
        tight, _ = make_controller(cfg)
        if args.fallback == "c":
            if args.bundle is not None:
                lib = Path(args.bundle) / "libsmpc_ctrl.so"
                if not lib.is_file():
                    lib = compile_shared(args.bundle, Path(tempfile.mkdtemp(prefix="smpc_rt_lib_")) / "libsmpc_ctrl.so")
            else:
                tmp = tempfile.TemporaryDirectory(prefix="smpc_rt_run_")
                build_bundle(cfg, tmp.name, compile=False)
                lib = compile_shared(tmp.name)
            fallback: Any = CController(lib)
        else:
            fallback = tight
        primary: Any = None
        estimator: Any = None  # the tightened model's filter unless the primary brings its design's
        if args.primary == "sdp":
            primary = Chapter6SDP(Ts=Ts, W=problem.W, theta0=args.theta0)
        elif args.primary == "sdp-c":
            from experiments.rt_primary_sdp_c import Chapter6SDPC

            primary = Chapter6SDPC(Ts=Ts, W=problem.W, theta0=args.theta0)
        elif args.primary == "ofb-c":
            from experiments.rt_primary_sdp_c import Chapter6OutputFeedbackC, output_feedback_estimator

            primary = Chapter6OutputFeedbackC(Ts=Ts, W=problem.W, theta0=args.theta0)
            estimator = output_feedback_estimator(Ts, problem.W)  # the design's filter: its P_e tightens the primary
        if estimator is None:
            estimator = make_estimator(tight.system, problem.W)
        if args.rig == "udp":
            rig: Any = UDPRig(args.host, args.port, theta0=args.theta0, key_file=args.key_file)
        else:
            rig = InProcessRig(theta0=args.theta0, Ts=Ts, W=problem.W, seed=args.seed)
        if args.log:
            log = Path(args.log)
        else:  # the summary alone: the logs go to a temporary directory
            logdir = tempfile.TemporaryDirectory(prefix="smpc_rt_log_")
            log = Path(logdir.name) / "run.csv"
        budget = args.budget if args.budget is not None else 0.6 * Ts
        r = run_loop(rig, primary, fallback, Ts=Ts, duration=args.duration, budget=budget, log_path=log,
                     estimator=estimator, primary_worker="process",
                     rt_priority=args.rt_priority,
                     metadata={"command": "smpc rt run", "rig": args.rig, "primary": args.primary,
                               "fallback_kind": args.fallback, "theta0": args.theta0,
                               "authenticated": args.rig == "udp" and args.key_file is not None})
        summary = {**r.summary(), "log": str(r.log_path) if args.log else None,
                   "timing": str(r.timing_path) if args.log else None, "Ts": Ts, "budget": budget}
    finally:
        for d in (tmp, logdir):
            if d is not None:
                d.cleanup()
    text = json.dumps(summary, indent=2)
    if args.json:
        Path(args.json).write_text(text + "\n")
    print(text)
    return 0


def register(subparsers: Any) -> None:
    """Add the ``rt`` command group to an argparse ``subparsers`` object."""
    rt = subparsers.add_parser("rt", help="deploy the SMPC to the rig: C bundle, rig server, benchmark, loop")
    sub = rt.add_subparsers(dest="rt_command", required=True)
    b = sub.add_parser("build", help="write (and compile) the C bundle of the offline-tightened SMPC")
    b.add_argument("--config", default=None, help="TOML build configuration (default: the arm example of 6.6)")
    b.add_argument("--out", required=True, help="output directory")
    b.add_argument("--no-compile", action="store_true", help="only write the sources")
    b.set_defaults(func=_build)
    s = sub.add_parser("rig-server", help="serve the virtual rig over UDP in real time")
    s.add_argument("--host", default="127.0.0.1")
    s.add_argument("--port", type=int, default=5600)
    s.add_argument("--params", default="default")
    s.add_argument("--effects", nargs="*", default=[], help="effect ids of plants.flexible_arm.effects")
    s.add_argument("--Ts", type=float, default=0.02, help="rig period [s]")
    s.add_argument("--W", type=float, default=4e-4, help="disturbance torque variance [(N m)^2]")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--duration", type=float, default=0.0, help="stop after S seconds of a session (0: until BYE)")
    s.add_argument("--key-file", default=None, metavar="FILE",
                   help="shared key (16-1024 bytes): authenticate every packet (HMAC-SHA256, rt/protocol.py)")
    s.add_argument("--json", default=None, metavar="FILE",
                   help="write the report (sessions, refused_*/dropped_*/replayed_*/clamped_* counters) here when "
                        "the server stops (also on SIGTERM)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_rig_server)
    be = sub.add_parser(
        "bench", help="time the compiled QP against daqp, piqp and osqp on the same QPs and states",
        description="Median and p99 solve time [us] of the compiled QP ladder (ours, the C library via ctypes; "
                    "ours.native: smpc_rt --bench on the same states) against daqp, piqp and osqp (skipped with a "
                    "note when not installed) on the same QP data and random arm states. max_abs_err = max over "
                    "the states of |u - u_ref|, u_ref an exact reference solve: the KKT system on the active set "
                    "of PIQP's answer, certified optimal (PIQP's own solution where the certificate fails, "
                    "counted in reference.piqp_fallbacks). See experiments/benchmarks/rt_bench.py.")
    be.add_argument("--states", type=int, default=500, help="random states (default 500)")
    be.add_argument("--repeats", type=int, default=3, help="solves per state; the fastest counts (default 3)")
    be.add_argument("--seed", type=int, default=0)
    be.add_argument("--native-solves", type=int, default=20000, help="smpc_rt --bench solves (0: skip)")
    be.add_argument("--closed-loop-runs", type=int, default=10,
                    help="runs of the chapter 6 manoeuvre whose states form the second problem set, solved in "
                         "order with warm starts ('closed_loop' in the JSON; 0: skip)")
    be.add_argument("--closed-loop-steps", type=int, default=250, help="samples per closed-loop run")
    be.add_argument("--json", default=None, help="also write the JSON here")
    be.add_argument("--quiet", action="store_true", help="no progress or table on stderr")
    be.set_defaults(func=_bench)
    r = sub.add_parser("run", help="run the Python real-time loop against a rig",
                       description="The loop of rt/loop.py: the primary (none, or the chapter 6 SDP SMPC in a child "
                                   "process) guarded by the fallback (the compiled QP, or the Python TightenedSMPC), "
                                   "on the in-process virtual rig or a rig server over UDP. Prints the JSON summary "
                                   "(steps, deadline misses, which controller acted how often, jitter quantiles).")
    r.add_argument("--rig", choices=("inprocess", "udp"), default="inprocess")
    r.add_argument("--host", default="127.0.0.1", help="rig server address (--rig udp)")
    r.add_argument("--port", type=int, default=5600, help="rig server port (--rig udp)")
    r.add_argument("--primary", choices=("none", "sdp", "sdp-c", "ofb-c"), default="none",
                   help="sdp: the chapter 6 StochasticMPC in a child process (the process worker); sdp-c: the same "
                        "SMPC on the C structured solver (rt/sdp_codegen.py), built in the child; ofb-c: the "
                        "output-feedback SMPC in C, designed for the loop's Kalman filter (hub 1.7 mrad, tip 0.5 mm)")
    r.add_argument("--fallback", choices=("c", "python"), default="c",
                   help="c: the compiled QP (built in a temporary directory unless --bundle); python: TightenedSMPC")
    r.add_argument("--bundle", default=None, help="a bundle written by smpc rt build (its Ts is used)")
    r.add_argument("--duration", type=float, default=20.0, help="run length [s] (default 20)")
    r.add_argument("--Ts", type=float, default=None, help="period [s] (default 0.02, or the bundle's)")
    r.add_argument("--budget", type=float, default=None, help="the primary's time budget [s] (default 0.6 Ts)")
    r.add_argument("--log", default=None, help="rig-log CSV (timing CSV and JSON sidecar next to it)")
    r.add_argument("--theta0", type=float, default=-math.pi / 2, help="initial hub angle [rad] (default -pi/2)")
    r.add_argument("--seed", type=int, default=0, help="noise seed of the in-process rig")
    r.add_argument("--rt-priority", type=int, default=None, help="SCHED_FIFO priority of the loop (needs privilege)")
    r.add_argument("--key-file", default=None, metavar="FILE",
                   help="the rig server's shared key (--rig udp): authenticated packets")
    r.add_argument("--json", default=None, help="also write the summary here")
    r.set_defaults(func=_run)
