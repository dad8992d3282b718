"""``smpc rt ...``: deployment commands (C bundle, rig server). Wired into experiments/cli.py by ``register``.

::

    smpc rt build [--config FILE] --out DIR [--no-compile]
    smpc rt rig-server [--host 127.0.0.1] [--port 5600] [--params NAME] [--effects ID ...]
                       [--Ts 0.02] [--W 4e-4] [--seed 0] [--duration S] [--quiet]
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

__all__ = ["register"]


def _build(args: argparse.Namespace) -> int:
    from rt.binding import BuildError
    from rt.build import build_bundle, load_build_config
    from smpc.errors import ValidationError

    try:
        cfg = load_build_config(args.config)
        res = build_bundle(cfg, args.out, compile=not args.no_compile)
    except ValidationError as exc:
        print(f"smpc rt build: {exc}", file=sys.stderr)
        return 2
    except BuildError as exc:
        print(f"smpc rt build: {exc}", file=sys.stderr)
        return 1
    info: dict[str, Any] = {"out": str(res.out), "library": str(res.library) if res.library else None,
                            "executable": str(res.executable) if res.executable else None,
                            "nv": res.controller.qp.n_variables, "nc": res.controller.qp.n_constraints,
                            "terminal_mean_only": res.controller.terminal_mean_only}
    print(json.dumps(info))
    return 0


def _rig_server(args: argparse.Namespace) -> int:
    from rt.rig_server import RigServerConfig, serve
    from smpc.errors import ValidationError

    try:
        cfg = RigServerConfig(host=args.host, port=args.port, params=args.params, effects=tuple(args.effects or ()),
                              Ts=args.Ts, W=args.W, seed=args.seed, duration=args.duration)
        summary = serve(cfg, verbose=not args.quiet)
    except ValidationError as exc:
        print(f"smpc rt rig-server: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(json.dumps(summary))
    return 0


def register(subparsers: Any) -> None:
    """Add the ``rt`` command group to an argparse ``subparsers`` object."""
    rt = subparsers.add_parser("rt", help="deploy the SMPC to the rig: C bundle, rig server")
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
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_rig_server)
